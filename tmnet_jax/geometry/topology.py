"""Mesh connectivity helpers shared by registration, ACAP features and reconstruction."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp


def directed_edges(faces: np.ndarray, num_vertices: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unique directed edges of a triangle mesh and their multiplicity.

    Every face contributes its 6 directed edges (both directions of its 3 sides).
    Returns (src, dst, count), each (E,), with edges sorted by (src, dst); count
    is how many faces contain the edge (2 inside a closed mesh).
    """
    f = np.asarray(faces, dtype=np.int64)
    src = np.concatenate([f[:, 0], f[:, 1], f[:, 1], f[:, 2], f[:, 2], f[:, 0]])
    dst = np.concatenate([f[:, 1], f[:, 0], f[:, 2], f[:, 1], f[:, 0], f[:, 2]])
    keys, count = np.unique(src * num_vertices + dst, return_counts=True)
    return keys // num_vertices, keys % num_vertices, count


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    face_n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 * area
    corners = f.ravel()
    repeated = np.repeat(face_n, 3, axis=0)
    normals = np.stack([np.bincount(corners, weights=repeated[:, c], minlength=len(v)) for c in range(3)], 1)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    return normals / np.maximum(length, 1e-300)


def cotangent_weights(vertices: np.ndarray, faces: np.ndarray, src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Cotangent weights 0.5 (cot a + cot b) of the given edges (E,), from libigl."""
    import igl

    lap = igl.cotmatrix(np.ascontiguousarray(vertices, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64))
    lap = sp.csr_matrix(lap)
    return np.asarray(lap[src, dst]).ravel()


def skew(vectors: np.ndarray) -> np.ndarray:
    """Cross-product matrices [v]_x of vectors (..., 3) -> (..., 3, 3)."""
    v = np.asarray(vectors)
    out = np.zeros(v.shape[:-1] + (3, 3), dtype=v.dtype)
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def rodrigues(rotvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of axis-angle vectors (..., 3)."""
    w = np.asarray(rotvecs, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = skew(w)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    return np.eye(3) + a * k + b * (k @ k)


class BlockPattern:
    """Assembles a sparse matrix of 3x3 blocks whose positions never change.

    The block positions (block_rows, block_cols) are fixed at construction; each
    call to `matrix(blocks)` with new (M, 3, 3) values returns the summed CSR
    matrix (duplicates added) in a few milliseconds, without re-sorting.
    """

    def __init__(self, block_rows: np.ndarray, block_cols: np.ndarray, num_blocks: int):
        br = np.asarray(block_rows, dtype=np.int64)
        bc = np.asarray(block_cols, dtype=np.int64)
        r3 = np.arange(3)
        rows = (3 * br[:, None, None] + r3[None, :, None]) + 0 * r3[None, None, :]
        cols = (3 * bc[:, None, None] + r3[None, None, :]) + 0 * r3[None, :, None]
        n = 3 * num_blocks
        keys, self._inverse = np.unique(rows.ravel() * n + cols.ravel(), return_inverse=True)
        self._inverse = self._inverse.ravel()
        self._rows = keys // n
        self._indices = (keys % n).astype(np.int32)
        self._indptr = np.searchsorted(self._rows, np.arange(n + 1)).astype(np.int32)
        self.shape = (n, n)
        self.num_entries = len(keys)
        self.num_blocks = len(br)

    def matrix(self, blocks: np.ndarray) -> sp.csr_matrix:
        """CSR matrix from block values (M, 3, 3) in the order of construction."""
        data = np.bincount(self._inverse, weights=np.asarray(blocks).ravel(), minlength=self.num_entries)
        return sp.csr_matrix((data, self._indices, self._indptr), shape=self.shape)

    def diagonal(self, blocks: np.ndarray) -> np.ndarray:
        """Diagonal of the assembled matrix, without building it."""
        data = np.bincount(self._inverse, weights=np.asarray(blocks).ravel(), minlength=self.num_entries)
        on_diag = self._rows == self._indices
        diag = np.zeros(self.shape[0])
        diag[self._rows[on_diag]] = data[on_diag]
        return diag
