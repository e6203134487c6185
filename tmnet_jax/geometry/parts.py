"""Splitting a textured mesh into parts: by its groups, or by connected components
(vertices duplicated along texture seams are welded first), with small pieces
merged into their nearest neighbour so that screws and trims do not become parts."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.textured import TexturedMesh, concatenate


@dataclass(frozen=True)
class SplitConfig:
    """How a single mesh becomes parts.

    mode: "components" (connected pieces) or "groups" (the file's groups / objects).
    min_area_fraction: pieces with less than this fraction of the total surface
        area are merged into the nearest other piece.
    max_parts: merge the smallest pieces until at most this many remain.
    """

    mode: str = "components"
    min_area_fraction: float = 0.01
    max_parts: int = 16


def submesh(mesh: TexturedMesh, face_mask: np.ndarray, source: str | None = None) -> TexturedMesh:
    """The faces selected by a boolean mask (F,), with unused vertices removed."""
    faces = mesh.faces[face_mask]
    used, inverse = np.unique(faces, return_inverse=True)
    return TexturedMesh(
        mesh.vertices[used],
        inverse.reshape(-1, 3).astype(np.int64),
        mesh.materials,
        mesh.face_material[face_mask],
        None if mesh.uv is None else mesh.uv[used],
        None if mesh.vertex_colors is None else mesh.vertex_colors[used],
        source or mesh.source,
    )


def face_components(vertices: np.ndarray, faces: np.ndarray, weld_tolerance: float = 1e-6) -> np.ndarray:
    """Connected-component label (F,) of each face, vertices closer than
    `weld_tolerance` x the bounding-box diagonal counted as one."""
    diag = float(np.linalg.norm(vertices.max(0) - vertices.min(0))) or 1.0
    keys = np.round((vertices - vertices.min(0)) / (weld_tolerance * diag)).astype(np.int64)
    _, welded = np.unique(keys, axis=0, return_inverse=True)
    f = welded.reshape(-1)[faces]
    n = int(welded.max()) + 1
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    graph = sp.coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    _, labels = connected_components(graph, directed=False)
    return labels[f[:, 0]]


def _area(mesh: TexturedMesh) -> float:
    tri = mesh.vertices[mesh.faces]
    return float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())


def _merge_small(pieces: list[TexturedMesh], config: SplitConfig) -> list[TexturedMesh]:
    pieces = list(pieces)
    while len(pieces) > 1:
        areas = np.array([_area(p) for p in pieces])
        smallest = int(np.argmin(areas))
        if areas[smallest] >= config.min_area_fraction * areas.sum() and len(pieces) <= config.max_parts:
            break
        small = pieces.pop(smallest)
        tree_points = cKDTree(small.vertices)
        distances = [tree_points.query(p.vertices, k=1)[0].min() for p in pieces]
        target = int(np.argmin(distances))
        pieces[target] = concatenate([pieces[target], small], source=pieces[target].source)
    return pieces


def split_into_parts(
    named_pieces: list[tuple[str, TexturedMesh]], config: SplitConfig = SplitConfig()
) -> dict[str, TexturedMesh]:
    """Parts {part_00: mesh, ...} of a shape read as [(name, piece)], largest part first."""
    if not named_pieces:
        raise ShapeError("no geometry to split into parts")
    if config.mode == "groups":
        groups: dict[str, list[TexturedMesh]] = {}
        for name, piece in named_pieces:
            groups.setdefault(name, []).append(piece)
        pieces = [concatenate(g, source=g[0].source) for g in groups.values()]
    elif config.mode == "components":
        whole = concatenate([p for _, p in named_pieces], source=named_pieces[0][1].source)
        labels = face_components(whole.vertices, whole.faces)
        pieces = [submesh(whole, labels == k) for k in np.unique(labels)]
    else:
        raise ShapeError(f"unknown split mode {config.mode!r}; expected 'components' or 'groups'")
    pieces = _merge_small(pieces, config)
    pieces.sort(key=_area, reverse=True)
    return {f"part_{k:02d}": p for k, p in enumerate(pieces)}
