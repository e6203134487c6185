"""The in-memory results of inference: a textured shape, and a given shape in the box representation; the
names of results and the record of a generated structure."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.sampling.geometry import GeneratedGeometry


@dataclass(frozen=True, eq=False)
class TexturedShape:
    """One textured result, in memory.

    name: its result folder name (shape_<seed>_<k>, <shape>_<k>, step_<k>); parts: part name -> the
    part's box as a TexturedMesh with its RGBA atlas; record: what structure.json holds (structure,
    "transparent" per part, "texture_from" for mirror partners); textures: part index -> {"patches"
    (6, l, l, C) in [-1, 1] (and "top", "bottom" index maps when sampled)}; geometry: the decoded
    shape when it came from the SP-VAE (None for a given shape's own boxes).
    """

    name: str
    parts: dict[str, TexturedMesh]
    record: dict[str, Any]
    textures: dict[int, dict] = field(repr=False)
    geometry: GeneratedGeometry | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class BoxedInput:
    """A given untextured shape in the box representation, ready for texturing.

    name: the shape's name; exists (n,) bool; vertices (n, N, 3) registered boxes; features (n, N, 9)
    normalised ACAP features; structure (n, 2n+9); latents (n, d) PartVAE posterior means;
    registration_seconds: the time the box representation took.
    """

    name: str
    exists: np.ndarray
    vertices: np.ndarray
    features: np.ndarray
    structure: np.ndarray
    latents: np.ndarray
    registration_seconds: float
    meshes: dict[int, Mesh] = field(default_factory=dict, repr=False)


def sample_name(seed: int, k: int) -> str:
    """shape_<seed>_<k:04d>: generated shape k of a seed."""
    return f"shape_{seed}_{k:04d}"


def step_name(k: int) -> str:
    """step_<k:02d>: step k of an interpolation."""
    return f"step_{k:02d}"


def structure_record(sample, part_names: tuple[str, ...]) -> dict[str, Any]:
    """A GeneratedGeometry's decoded structure code as named JSON fields (present parts only) and the mirror pairs."""
    layout = StructureLayout(len(part_names))
    out = {}
    for i in np.flatnonzero(sample.exists):
        code = sample.structure[i]
        out[part_names[i]] = {
            "center": code[layout.center].tolist(),
            "supports": [part_names[j] for j in np.flatnonzero(code[layout.supports] > 0.5)],
            "supported_by": [part_names[j] for j in np.flatnonzero(code[layout.supported_by] > 0.5)],
            "symmetric": bool(code[layout.symmetric] > 0.5),
            "plane": code[layout.plane].tolist(),
        }
    return {"parts": out, "mirror_pairs": [[part_names[p.source], part_names[p.target]] for p in sample.shape.pairs]}
