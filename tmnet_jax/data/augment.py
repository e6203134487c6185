"""Augmentation of small data sets: mirrored and rescaled copies of the training shapes.

`tmnet data prepare --mirror --scale SX,SY,SZ ...` adds, for every shape of the training split, a copy
mirrored left to right (`NAME~mirror`: x -> -x, faces turned to keep their winding, left and right parts
swapping names) and one copy per scaling (`NAME~scale0.9x1x1.1`: x, y and z times those factors, about the
origin of the metric frame, so the copy still stands on the floor). A copy's name says how it was made, so
its reference meshes are rebuilt from the raw shape (`augmented_parts`); copies always belong to the training
split of the shape they come from, so nothing of a test shape leaks into training.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.categories import get_category, mirror_part
from tmnet_jax.geometry.textured import TexturedMesh

SEPARATOR = "~"
MIRROR = "mirror"
_SCALE = re.compile(r"scale([0-9.]+)x([0-9.]+)x([0-9.]+)")


@dataclass(frozen=True)
class AugmentConfig:
    """mirror: add a mirrored copy of every training shape. scales: ((sx, sy, sz), ...) factors, one rescaled
    copy of every training shape each (each factor in [0.5, 2])."""

    mirror: bool = False
    scales: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self):
        for factors in self.scales:
            if len(factors) != 3 or not all(0.5 <= float(f) <= 2.0 for f in factors):
                raise TmnetError(f"augment scale {factors!r}: expected three factors from 0.5 to 2")

    @classmethod
    def from_dict(cls, recorded: dict | None) -> "AugmentConfig":
        """The AugmentConfig a manifest's "config" recorded (none recorded: no augmentation)."""
        recorded = recorded or {}
        return cls(bool(recorded.get("mirror", False)), tuple(tuple(f) for f in recorded.get("scales", ())))

    def variants(self) -> list[str]:
        """The copies each training shape gets, as name suffixes: "mirror", "scale0.9x1x1.1", ..."""
        return ([MIRROR] if self.mirror else []) + [scale_variant(f) for f in self.scales]


def scale_variant(factors) -> str:
    """The variant name of a scaling: (0.9, 1.0, 1.1) -> "scale0.9x1x1.1"."""
    return "scale" + "x".join(f"{float(f):g}" for f in factors)


def base_name(name: str) -> str:
    """The raw shape a (possibly augmented) shape name comes from: "chair_3~mirror" -> "chair_3"."""
    return name.split(SEPARATOR, 1)[0]


def different_shapes(a: str, b: str) -> bool:
    """Whether two data set names are different shapes, not one shape and its copy (or two copies of one): the
    nearest *other* training shape of a baseline must not be the shape's own mirror image."""
    return base_name(a) != base_name(b)


def variant_of(name: str) -> str | None:
    """The variant of an augmented shape name ("mirror", "scale..."), None for a shape as it came."""
    return name.split(SEPARATOR, 1)[1] if SEPARATOR in name else None


def _transformed(mesh: TexturedMesh, factors: np.ndarray) -> TexturedMesh:
    faces = mesh.faces if np.prod(factors) > 0 else mesh.faces[:, ::-1]  # a reflection turns the winding
    return TexturedMesh(
        mesh.vertices * factors, faces, mesh.materials, mesh.face_material, mesh.uv, mesh.vertex_colors, mesh.source
    )


def augmented_parts(parts: dict[str, TexturedMesh], variant: str | None, category: str) -> dict[str, TexturedMesh]:
    """A raw shape's parts {part: mesh} as the copy `variant` has them (themselves for None); TmnetError for an
    unknown variant."""
    if variant is None:
        return parts
    if variant == MIRROR:
        mirrored = {mirror_part(category, p): _transformed(m, np.array([-1.0, 1.0, 1.0])) for p, m in parts.items()}
        return dict(sorted(mirrored.items(), key=lambda kv: get_category(category).part_index(kv[0])))
    match = _SCALE.fullmatch(variant)
    if match is None:
        raise TmnetError(f"unknown augmentation {variant!r} (expected {MIRROR!r} or scaleSXxSYxSZ)")
    factors = np.array([float(g) for g in match.groups()])
    return {p: _transformed(m, factors) for p, m in parts.items()}
