"""Fitting the template box to a part: axis-aligned (default) or oriented bounding box."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BoxFrame:
    """A box in world coordinates: x_world = origin + axes @ (u * extents), u in [0, 1]^3.

    origin: (3,) world position of the box corner u = 0. axes: (3, 3) rotation
    whose columns are the box's x, y, z directions. extents: (3,) edge lengths.
    """

    origin: np.ndarray
    axes: np.ndarray
    extents: np.ndarray

    def place(self, unit_points: np.ndarray) -> np.ndarray:
        """Map points of the unit box (M, 3) to world coordinates (M, 3)."""
        return self.origin + (np.asarray(unit_points) * self.extents) @ self.axes.T

    @property
    def center(self) -> np.ndarray:
        return self.place(np.full((1, 3), 0.5))[0]


def _padded_extents(extents: np.ndarray, min_fraction: float) -> np.ndarray:
    """Give flat directions a minimum thickness (a fraction of the largest extent)."""
    return np.maximum(extents, min_fraction * float(extents.max()))


def _align_to_world(rotation: np.ndarray) -> np.ndarray:
    """Permute and flip the columns of a rotation so they are closest to the world axes."""
    remaining = [0, 1, 2]
    cols = np.zeros((3, 3))
    for world_axis in np.argsort(-np.abs(rotation).max(axis=1)):
        best = max(remaining, key=lambda c: abs(rotation[world_axis, c]))
        remaining.remove(best)
        cols[:, world_axis] = rotation[:, best] * np.sign(rotation[world_axis, best] or 1.0)
    if np.linalg.det(cols) < 0:
        weakest = int(np.argmin(np.abs(np.diag(cols))))
        cols[:, weakest] *= -1
    return cols


def fit_box(vertices: np.ndarray, oriented: bool = False, min_extent_fraction: float = 0.02) -> BoxFrame:
    """Fit a box to a point set (N, 3).

    Axis-aligned by default (the authors' `lo + V * (hi - lo)`); with
    `oriented=True` the minimum-volume oriented box (trimesh), its axes permuted
    to be nearest the world axes so that the template's faces keep their meaning
    (top stays up, front stays front). Directions thinner than
    `min_extent_fraction` of the largest extent are padded symmetrically.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if not oriented:
        lo, hi = v.min(0), v.max(0)
        extents = hi - lo
        padded = _padded_extents(extents, min_extent_fraction)
        return BoxFrame(lo - 0.5 * (padded - extents), np.eye(3), padded)
    import trimesh

    to_origin, _ = trimesh.bounds.oriented_bounds(v)
    rotation = _align_to_world(np.linalg.inv(to_origin)[:3, :3])
    local = v @ rotation  # coordinates along the box axes
    lo, hi = local.min(0), local.max(0)
    extents = hi - lo
    padded = _padded_extents(extents, min_extent_fraction)
    lo = lo - 0.5 * (padded - extents)
    return BoxFrame(rotation @ lo, rotation, padded)
