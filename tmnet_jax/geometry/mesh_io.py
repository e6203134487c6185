"""Reading, validating and writing triangle meshes (trimesh front end).

Every check raises InvalidMeshError naming the source (a file path or a part
name) and the problem in one line.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.fileio import atomic_write_bytes

# A mesh whose total area is below this fraction of its squared bounding-box
# diagonal has no usable surface.
_DEGENERATE_AREA_FRACTION = 1e-12


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh: vertices (N, 3) float64, faces (F, 3) int64, and its source name."""

    vertices: np.ndarray
    faces: np.ndarray
    source: str = "<mesh>"

    @property
    def diagonal(self) -> float:
        """Length of the bounding-box diagonal."""
        return float(np.linalg.norm(self.vertices.max(0) - self.vertices.min(0)))


def exception_line(exc: BaseException, limit: int = 200) -> str:
    """`Type: message` of an exception on one line (whitespace and line breaks collapsed), cut to `limit`
    characters: third-party readers put raw file bytes and newlines in their messages."""
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text[:limit]}" if text else type(exc).__name__


def triangulate_polygons(faces: Sequence[Sequence[int]] | np.ndarray, source: str = "<mesh>") -> np.ndarray:
    """Fan-triangulate polygon faces (any mix of sizes >= 3) into (F, 3) int64 triangles."""
    if isinstance(faces, np.ndarray) and faces.dtype != object and faces.ndim == 2:
        polys = faces
        if polys.shape[1] == 3:
            return polys.astype(np.int64, copy=False)
        if polys.shape[1] < 3:
            raise InvalidMeshError(source, f"faces have {polys.shape[1]} corners; at least 3 are needed")
        k = polys.shape[1]
        tris = [np.stack([polys[:, 0], polys[:, i], polys[:, i + 1]], 1) for i in range(1, k - 1)]
        return np.concatenate(tris).astype(np.int64)
    out: list[list[int]] = []
    for n, face in enumerate(faces):
        face = list(face)
        if len(face) < 3:
            raise InvalidMeshError(source, f"face {n} has {len(face)} corners; at least 3 are needed")
        out.extend([face[0], face[i], face[i + 1]] for i in range(1, len(face) - 1))
    return np.asarray(out, dtype=np.int64).reshape(-1, 3)


def validate_mesh(vertices, faces, source: str = "<mesh>") -> Mesh:
    """Check and normalise a mesh; returns a Mesh with float64 vertices and int64 triangles.

    Raises InvalidMeshError for: no vertices or faces, non-finite vertices, face
    indices out of range, or a degenerate mesh (zero total area). Polygon faces
    are fan-triangulated; zero-area triangles among good ones are dropped.
    """
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InvalidMeshError(source, f"vertices are not numeric ({exception_line(exc)})") from None
    if v.size == 0:
        raise InvalidMeshError(source, "mesh is empty (no vertices)")
    if v.ndim != 2 or v.shape[1] != 3:
        raise InvalidMeshError(source, f"vertices must have shape (N, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        bad = int(np.count_nonzero(~np.isfinite(v).all(axis=1)))
        raise InvalidMeshError(source, f"{bad} vertices are NaN or infinite")
    if faces is None or len(faces) == 0:
        raise InvalidMeshError(source, "mesh is empty (no faces)")
    f = triangulate_polygons(faces, source)
    if f.min() < 0 or f.max() >= len(v):
        raise InvalidMeshError(source, f"face indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    diag = float(np.linalg.norm(v.max(0) - v.min(0)))
    floor = _DEGENERATE_AREA_FRACTION * max(diag, np.finfo(float).tiny) ** 2
    if diag == 0.0 or area2.sum() <= floor:
        raise InvalidMeshError(source, "mesh is degenerate (zero surface area)")
    keep = area2 > floor * 1e-6
    return Mesh(np.ascontiguousarray(v), np.ascontiguousarray(f[keep]), source)


def existing_file(path: str | os.PathLike) -> Path:
    """The path of an existing regular file; InvalidMeshError naming it otherwise."""
    path = Path(path)
    if not path.exists():
        raise InvalidMeshError(str(path), "file does not exist")
    if path.is_dir():
        raise InvalidMeshError(str(path), "is a folder, not a mesh file")
    return path


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a mesh file (OBJ, PLY, STL, OFF, GLB/glTF ...) as one validated triangle mesh.

    Scenes are concatenated into one mesh in world coordinates. Raises
    InvalidMeshError naming the file when it is missing, unreadable or invalid.
    """
    import trimesh

    path = existing_file(path)
    source = str(path)
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise InvalidMeshError(source, f"cannot read mesh ({exception_line(exc)})") from None
    if not isinstance(loaded, trimesh.Trimesh):
        raise InvalidMeshError(source, "file holds no triangle mesh")
    return validate_mesh(loaded.vertices, loaded.faces, source)


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write an untextured mesh atomically; the format follows the suffix (.obj, .ply, .glb, .stl)."""
    import trimesh

    path = Path(path)
    mesh = trimesh.Trimesh(np.asarray(vertices), np.asarray(faces), process=False)
    data = mesh.export(file_type=path.suffix.lstrip(".").lower())
    atomic_write_bytes(path, data if isinstance(data, bytes) else data.encode())
