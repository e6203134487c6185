"""Structure code per part (docs/representation.md#structure-code): 2n + 9 values for a category of n parts.

Layout of one part's code (see `StructureLayout`):

    [0]                exists (1 / 0)
    [1, 1+n)           supports[j]: this part supports part j (1 / 0)
    [1+n, 1+2n)        supported_by[j]: part j supports this part (1 / 0)
    [1+2n, 4+2n)       center: mean of the part's vertices (world units)
    [4+2n]             symmetric: the part has a mirror-image partner (1 / 0)
    [5+2n, 9+2n)       symmetry plane (a, b, c, d): a x + b y + c z + d = 0, |(a, b, c)| = 1

Absent parts have an all-zero code. y is up: a part supports another when they
touch and its center lies lower.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.categories import Category, get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.metrics import SurfaceDistance


@dataclass(frozen=True)
class StructureLayout:
    """Slices of one part's structure code for a category with n parts."""

    n: int

    @property
    def size(self) -> int:
        return 2 * self.n + 9

    @property
    def exists(self) -> int:
        return 0

    @property
    def supports(self) -> slice:
        return slice(1, 1 + self.n)

    @property
    def supported_by(self) -> slice:
        return slice(1 + self.n, 1 + 2 * self.n)

    @property
    def center(self) -> slice:
        return slice(1 + 2 * self.n, 4 + 2 * self.n)

    @property
    def symmetric(self) -> int:
        return 4 + 2 * self.n

    @property
    def plane(self) -> slice:
        return slice(5 + 2 * self.n, 9 + 2 * self.n)

    def binary_mask(self) -> np.ndarray:
        """(2n + 9,) bool: which entries are binary (for logits / cross-entropy)."""
        mask = np.zeros(self.size, dtype=bool)
        mask[self.exists] = True
        mask[self.supports] = True
        mask[self.supported_by] = True
        mask[self.symmetric] = True
        return mask


@dataclass(frozen=True)
class StructureConfig:
    """Thresholds of the structure analysis, as fractions of the shape's bounding-box diagonal.

    contact: two parts touch when their surfaces come this close.
    symmetry: a part mirrored in a candidate plane must lie this close (mean
        distance) to its partner for the pair to count as symmetric.
    """

    contact: float = 0.02
    symmetry: float = 0.02


MIN_NORMAL = 1e-9  # planes with a shorter normal have none


def unit_plane(plane) -> np.ndarray:
    """A plane (4,) rescaled so that its normal has unit length; ShapeError when it has none."""
    p = np.asarray(plane, dtype=np.float64).reshape(-1)
    if p.shape != (4,) or not np.all(np.isfinite(p)):
        raise ShapeError(f"a plane must be four finite numbers (a, b, c, d), got {plane!r}")
    norm = float(np.linalg.norm(p[:3]))
    if norm < MIN_NORMAL:
        raise ShapeError(f"plane normal (a, b, c) must be non-zero, got {p[:3]}")
    return p / norm


def reflect_points(points: np.ndarray, plane) -> np.ndarray:
    """Points (..., 3) reflected in the plane (4,) a x + b y + c z + d = 0 (any non-zero normal length)."""
    p = unit_plane(plane)
    points = np.asarray(points, dtype=np.float64)
    return points - 2.0 * (points @ p[:3] + p[3])[..., None] * p[:3]


def _min_distance(a: Mesh, b: Mesh, dist_a: SurfaceDistance, dist_b: SurfaceDistance) -> float:
    return float(min(dist_b(a.vertices).min(), dist_a(b.vertices).min()))


def _mirror_error(a: Mesh, b: Mesh, dist_a: SurfaceDistance, dist_b: SurfaceDistance, plane: np.ndarray) -> float:
    """Mean distance between part a mirrored in `plane` and part b (both directions)."""
    return float(
        0.5 * (dist_b(reflect_points(a.vertices, plane)).mean() + dist_a(reflect_points(b.vertices, plane)).mean())
    )


def structure_codes(
    parts: Mapping[str, Mesh], category: str | Category, config: StructureConfig = StructureConfig()
) -> np.ndarray:
    """Structure codes (n, 2n + 9) of a shape given as {part name: Mesh} (absent parts omitted).

    Symmetry planes tried, in order: the shape's left-right plane (x = const
    through the bounding-box center), then its front-back plane (z = const).
    """
    cat = get_category(category)
    layout = StructureLayout(cat.num_parts)
    for name in parts:
        cat.part_index(name)  # raises UnknownPartError
    if not parts:
        raise ShapeError(f"a {cat.name} needs at least one part")
    present = [(cat.part_index(name), mesh) for name, mesh in parts.items()]
    present.sort(key=lambda item: item[0])
    all_v = np.concatenate([m.vertices for _, m in present])
    lo, hi = all_v.min(0), all_v.max(0)
    diag = float(np.linalg.norm(hi - lo))
    mid = 0.5 * (lo + hi)
    centers = {i: m.vertices.mean(0) for i, m in present}
    surfaces = {i: SurfaceDistance(m.vertices, m.faces) for i, m in present}
    codes = np.zeros((cat.num_parts, layout.size))
    for i, _ in present:
        codes[i, layout.exists] = 1.0
        codes[i, layout.center] = centers[i]
    for a_pos, (i, mi) in enumerate(present):
        for j, mj in present[a_pos + 1 :]:
            if _min_distance(mi, mj, surfaces[i], surfaces[j]) > config.contact * diag:
                continue
            lower, upper = (i, j) if centers[i][1] <= centers[j][1] else (j, i)
            codes[lower, layout.supports.start + upper] = 1.0
            codes[upper, layout.supported_by.start + lower] = 1.0
    planes = [np.array([1.0, 0.0, 0.0, -mid[0]]), np.array([0.0, 0.0, 1.0, -mid[2]])]
    for i, mi in present:
        for plane in planes:
            mirrored_center = reflect_points(centers[i][None], plane)[0]
            partners = [
                (_mirror_error(mi, mj, surfaces[i], surfaces[j], plane), j)
                for j, mj in present
                if j != i and np.linalg.norm(mirrored_center - centers[j]) <= 0.25 * diag  # cheap pre-filter
            ]
            if partners and min(partners)[0] <= config.symmetry * diag:
                codes[i, layout.symmetric] = 1.0
                codes[i, layout.plane] = plane
                break
    return codes
