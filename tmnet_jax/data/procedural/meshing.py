"""Small pieces every procedural builder shares: grid triangulation, texture conversion, the colour type."""

from __future__ import annotations

import numpy as np

RGB = tuple[float, float, float]  # a colour, each channel in [0, 1]


def grid_faces(rows: int, cols: int, offset: int = 0, flip: bool = False) -> np.ndarray:
    """Triangles (2 (rows - 1) (cols - 1), 3) int of a row-major grid of rows x cols vertices numbered from
    `offset`, wound counter-clockwise in (column, row) order (`flip`: the other way)."""
    idx = np.arange(rows * cols).reshape(rows, cols) + offset
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return tris[:, ::-1] if flip else tris


def to_rgba(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) float in [0, 1] -> (H, W, 4) uint8 RGBA, alpha 255 (rounded half to even)."""
    out = np.full(rgb.shape[:2] + (4,), 255, np.uint8)
    out[..., :3] = np.rint(np.clip(rgb, 0.0, 1.0) * 255.0)
    return out
