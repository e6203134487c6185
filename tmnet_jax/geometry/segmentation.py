"""Cutting one textured mesh into several along face labels, and finding the heights of its horizontal surfaces.

A cut assigns whole triangles to pieces (a triangle goes with the label of its centroid); no triangle is
split, so texture coordinates, vertex colours and materials pass through every cut unchanged and the
pieces together hold exactly the faces of the input. The boundary of a cut is therefore jagged by one
triangle, which box registration does not notice.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from tmnet_jax.geometry.parts import face_components, submesh
from tmnet_jax.geometry.textured import TexturedMesh

# A face counts as horizontal when its normal lies within this angle of +y (facing up) or -y (facing down).
HORIZONTAL_DEG = 30.0
# A piece of a cut with less than this share of the mesh's area is a crumb, whatever its label.
CRUMB_FRACTION = 0.002


def face_frames(mesh: TexturedMesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroids (F, 3), unit normals (F, 3), areas (F,)) of a mesh's faces, in its units; a degenerate face
    has a zero normal and zero area."""
    tri = mesh.vertices[mesh.faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(cross, axis=1)
    normals = np.divide(cross, norm[:, None], out=np.zeros_like(cross), where=norm[:, None] > 0)
    return tri.mean(1), normals, 0.5 * norm


def horizontal_level(
    centroids: np.ndarray,
    normals: np.ndarray,
    areas: np.ndarray,
    facing: str,
    y_range: tuple[float, float],
    mask: np.ndarray | None = None,
    bin_width: float = 0.01,
    highest_share: float | None = None,
) -> tuple[float, float] | None:
    """(height, area) of the largest horizontal surface facing "up" or "down" whose faces lie within y_range.

    Face areas are summed in height bins of bin_width (units of y) over the faces whose normal is within
    HORIZONTAL_DEG of the direction and whose centroid passes `mask` (F,) bool; the bin with the most area (with
    its two neighbours) wins, and its height is the area-weighted mean of the faces in those three bins. With
    highest_share, the highest bin holding at least that share of the most area wins instead (of stacked
    surfaces, the one on top: a cushion over the frame it hides). None when no face qualifies.
    """
    lo, hi = y_range
    cos = np.cos(np.radians(HORIZONTAL_DEG))
    ny = normals[:, 1] if facing == "up" else -normals[:, 1]
    keep = (ny > cos) & (centroids[:, 1] >= lo) & (centroids[:, 1] <= hi) & (areas > 0)
    if mask is not None:
        keep &= mask
    if not keep.any() or hi <= lo:
        return None
    y, a = centroids[keep, 1], areas[keep]
    bins = max(1, int(np.ceil((hi - lo) / bin_width)))
    index = np.minimum(((y - lo) / bin_width).astype(np.int64), bins - 1)
    per_bin = np.bincount(index, weights=a, minlength=bins)
    smoothed = np.convolve(per_bin, np.ones(3), mode="same")
    best = int(np.argmax(smoothed))
    if highest_share is not None:
        best = int(np.flatnonzero(smoothed >= highest_share * smoothed[best]).max())
    near = np.abs(index - best) <= 1
    return float(np.average(y[near], weights=a[near])), float(a[near].sum())


def split_by_labels(mesh: TexturedMesh, labels: np.ndarray, min_fraction: float = 0.02) -> list[TexturedMesh]:
    """The mesh cut into pieces: the faces of each label (F,) int, split further into connected components.

    A component with less than min_fraction of its label's area, or less than CRUMB_FRACTION of the mesh's (a
    sliver along a cut, a stray triangle), joins the nearest larger component, so a cut never makes crumbs.
    Pieces come largest first.
    """
    _, _, areas = face_frames(mesh)
    component = np.full(len(mesh.faces), -1, np.int64)
    own_label_area = []  # per component: the area of its label
    for label in np.unique(labels):
        faces = np.flatnonzero(labels == label)
        local = face_components(mesh.vertices, mesh.faces[faces])
        component[faces] = local + len(own_label_area)
        own_label_area += [areas[faces].sum()] * (int(local.max()) + 1)
    piece_area = np.bincount(component, weights=areas, minlength=len(own_label_area))
    small = (piece_area < min_fraction * np.array(own_label_area)) | (piece_area < CRUMB_FRACTION * areas.sum())
    if small.all():  # nothing is large: keep the largest
        small[np.argmax(piece_area)] = False
    if small.any():
        big_faces = np.flatnonzero(~small[component])
        tree = cKDTree(mesh.vertices[mesh.faces[big_faces]].mean(1))
        centroids = mesh.vertices[mesh.faces].mean(1)
        for piece in np.flatnonzero(small):
            faces = np.flatnonzero(component == piece)
            if not len(faces):
                continue
            _, nearest = tree.query(centroids[faces], k=1)
            target = np.bincount(component[big_faces[nearest]]).argmax()
            component[faces] = target
    kept = list(np.unique(component))
    kept.sort(key=lambda k: -areas[component == k].sum())
    return [submesh(mesh, component == k) for k in kept]


def quadrant_labels(centroids: np.ndarray, center: np.ndarray) -> np.ndarray:
    """Quadrant (F,) in 0..3 of each centroid (F, 3) around center (3,) in the x-z plane: 2 * (z < cz) + (x >= cx)."""
    return 2 * (centroids[:, 2] < center[2]).astype(np.int64) + (centroids[:, 0] >= center[0]).astype(np.int64)
