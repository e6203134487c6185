"""Geometric metrics: surface sampling and Chamfer distances."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """`count` points (count, 3) sampled uniformly by area on a triangle mesh (deterministic per seed)."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[np.asarray(faces)]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    chosen = rng.choice(len(tri), size=count, p=area / area.sum())
    r1, r2 = rng.random((2, count, 1))
    s = np.sqrt(r1)
    t = tri[chosen]
    return (1 - s) * t[:, 0] + s * (1 - r2) * t[:, 1] + s * r2 * t[:, 2]


class SurfaceDistance:
    """Closest points on one triangle mesh (libigl AABB tree, built once for many queries)."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        import igl

        self.v = np.ascontiguousarray(vertices, dtype=np.float64)
        self.f = np.ascontiguousarray(faces, dtype=np.int64)
        self.tree = igl.AABB()
        self.tree.init(self.v, self.f)

    def closest(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For points (M, 3): distance (M,), face index (M,) and closest surface point (M, 3)."""
        sq, face, closest = self.tree.squared_distance(self.v, self.f, np.ascontiguousarray(points, dtype=np.float64))
        return np.sqrt(np.maximum(sq, 0.0)), face, closest

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Euclidean distance (M,) from points (M, 3) to the surface."""
        return self.closest(points)[0]


def point_to_mesh_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Euclidean distance (M,) from each point (M, 3) to the nearest point of a triangle mesh."""
    return SurfaceDistance(vertices, faces)(points)


@dataclass(frozen=True)
class Chamfer:
    """Mean surface-to-surface distances in world units.

    a_to_b: mean distance from samples of mesh a to surface b; b_to_a likewise;
    symmetric: their mean. `relative(d)` divides everything by a length d.
    """

    a_to_b: float
    b_to_a: float

    @property
    def symmetric(self) -> float:
        return 0.5 * (self.a_to_b + self.b_to_a)

    def relative(self, length: float) -> "Chamfer":
        return Chamfer(self.a_to_b / length, self.b_to_a / length)


def chamfer_distance(va, fa, vb, fb, samples: int = 10000, seed: int = 0) -> Chamfer:
    """Symmetric Chamfer distance between two triangle meshes from `samples` area-uniform points each."""
    pa = sample_surface(va, fa, samples, seed)
    pb = sample_surface(vb, fb, samples, seed + 1)
    return Chamfer(float(point_to_mesh_distance(pa, vb, fb).mean()), float(point_to_mesh_distance(pb, va, fa).mean()))


def render_ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM (scikit-image, per channel averaged) between two uint8 renders (H, W, 3)."""
    from skimage.metrics import structural_similarity

    return float(structural_similarity(np.asarray(a), np.asarray(b), channel_axis=-1, data_range=255))
