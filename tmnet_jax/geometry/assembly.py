"""Assembling a generated shape from independently decoded parts.

A generative model decodes every part of a shape on its own: each part is the
category's template box deformed to fit it, an (N, 3) vertex array in template
vertex order, always meshed with `box.faces`. Nothing ties the parts together,
so two parts that should be mirror images (the left and right legs of a chair)
come out slightly different, and legs that should stand on the floor end at
slightly different heights. Assembly repairs both, using the shape's structure
code (see `tmnet_jax.geometry.structure`):

1. Mirror pairs (`symmetric_pairs`). Every existing part flagged symmetric is
   matched with the flagged part whose center lies nearest to its own center
   reflected in its decoded plane; mutual matches form a pair. The plane is
   snapped to a coordinate axis and moved to the midpoint of the two centers.
   The higher-index part (the target) is replaced by the lower-index part (the
   source) reflected in that plane (`mirror_part`), so the pair is exactly
   symmetric. A reflection turns a box inside out; re-indexing the reflected
   vertices with the template's own mirror permutation (`mirror_permutation`,
   lattice coordinate k -> grid - 1 - k along the mirror axis) turns it back, so
   the result meshed with `box.faces` is again an outward-oriented box.
2. Floor contact (`floor_parts`). Existing parts supported by no existing part
   rest on the floor (for a chair, normally the four legs). The floor level is
   the median of their lowest points; each is moved vertically (y only) so that
   its lowest point lies on that level.

Conventions: y is up, +z is the front, left is -x; lengths are world units of
the input. Absent parts are all zeros and are skipped everywhere.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.box import TemplateBox, box_for_grid
from tmnet_jax.geometry.structure import MIN_NORMAL, StructureLayout, reflect_points, unit_plane

# Flags (exists, symmetric, supported_by) count as set at or above this value.
FLAG_THRESHOLD = 0.5

# A decoded plane normal shorter than this is no direction: the part gets no partner.


@dataclass(frozen=True, eq=False)
class MirrorPair:
    """Two parts that are mirror images: target = source reflected in `plane`.

    source < target are part indices; axis (0 = x, 1 = y, 2 = z) is the
    plane's normal, plane = (a, b, c, d) with a x + b y + c z + d = 0 and
    (a, b, c) the unit vector along `axis`.
    """

    source: int
    target: int
    axis: int
    plane: np.ndarray


@dataclass(frozen=True, eq=False)
class AssembledShape:
    """The result of `assemble` (arrays are read-only).

    vertices: (n, N, 3) float64 part vertices in template order (absent parts zero).
    exists: (n,) bool. pairs: the mirror pairs applied (all found ones, even
    when mirroring was off). floor: (k,) int64 indices of the floor parts.
    box: the template box whose faces mesh every part.
    """

    vertices: np.ndarray
    exists: np.ndarray
    pairs: tuple[MirrorPair, ...]
    floor: np.ndarray
    box: TemplateBox

    def merged(self) -> tuple[np.ndarray, np.ndarray]:
        """One mesh of the existing parts in part order: vertices (k N, 3), faces (k F, 3) int64."""
        return merge_parts(self.vertices, self.exists, self.box)


# ---------------------------------------------------------------------------
# Mirroring one part


def _check_axis(axis: int) -> int:
    if int(axis) != axis or not 0 <= int(axis) <= 2:
        raise ShapeError(f"mirror axis must be 0, 1 or 2 (x, y, z), got {axis!r}")
    return int(axis)


@lru_cache(maxsize=None)
def _mirror_permutation(grid: tuple[int, int, int], axis: int) -> np.ndarray:
    lattice = box_for_grid(grid).lattice
    g = np.array(grid)
    mirrored = lattice.copy()
    mirrored[:, axis] = g[axis] - 1 - lattice[:, axis]
    key = lambda lat: (lat[:, 0] * g[1] + lat[:, 1]) * g[2] + lat[:, 2]  # noqa: E731
    order = np.argsort(key(lattice))
    perm = order[np.searchsorted(key(lattice)[order], key(mirrored))]
    perm.setflags(write=False)
    return perm


def mirror_permutation(box: TemplateBox, axis: int) -> np.ndarray:
    """(N,) int64: for template vertex i, the index of the vertex at its mirror image.

    The mirror is the box's mid-plane perpendicular to `axis` (0 = x, 1 = y,
    2 = z): lattice coordinate k along `axis` becomes grid[axis] - 1 - k. The
    permutation is an involution; cached per (box grid, axis), read-only.
    """
    perm = _mirror_permutation(tuple(int(g) for g in box.grid), _check_axis(axis))
    if len(perm) != box.num_vertices:
        raise ShapeError(f"template box has {box.num_vertices} vertices; its grid {box.grid} gives {len(perm)}")
    return perm


def _dominant_axis(normal: np.ndarray) -> int:
    return int(np.argmax(np.abs(normal)))


def _part_array(vertices, box: TemplateBox, name: str) -> np.ndarray:
    v = np.asarray(vertices, dtype=np.float64)
    if v.shape != (box.num_vertices, 3):
        raise ShapeError(f"{name} must have shape ({box.num_vertices}, 3) for this template box, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ShapeError(f"{name} holds NaN or infinite coordinates")
    return v


def mirror_part(vertices: np.ndarray, plane, box: TemplateBox, axis: int | None = None) -> np.ndarray:
    """A part (N, 3) reflected in `plane` (4,), re-indexed to be an outward box again.

    `axis` is the template axis the plane is perpendicular to (default: the
    largest component of the plane's normal). Returns (N, 3) float64 in the
    input's units: vertex i of the result is the reflection of the vertex at
    i's mirror position, so meshed with `box.faces` it keeps outward faces
    and the template box (plane through its middle) maps onto itself. The
    enclosed volume is preserved exactly for flat lattice quads; bent quads
    come out split along their other diagonal, so it is preserved up to that.
    """
    v = _part_array(vertices, box, "part vertices")
    p = unit_plane(plane)
    axis = _dominant_axis(p[:3]) if axis is None else _check_axis(axis)
    return reflect_points(v, p)[mirror_permutation(box, axis)]


def mirror_error(
    vertices_a: np.ndarray, vertices_b: np.ndarray, plane, box: TemplateBox, axis: int | None = None
) -> float:
    """Mean distance (world units) between part b (N, 3) and part a (N, 3) mirrored in `plane` (4,).

    0 for an exact mirror pair; vertex-to-vertex in template order.
    """
    b = _part_array(vertices_b, box, "vertices_b")
    return float(np.linalg.norm(b - mirror_part(vertices_a, plane, box, axis), axis=1).mean())


# ---------------------------------------------------------------------------
# Reading the structure code


def _exists_mask(exists) -> np.ndarray:
    """(n,) bool from exists flags (bool, or numbers: set at >= 0.5); ShapeError unless 1-D."""
    e = np.asarray(exists)
    if e.ndim != 1:
        raise ShapeError(f"exists must have shape (n,), got {e.shape}")
    return e.astype(bool) if e.dtype == bool else np.asarray(e, dtype=np.float64) >= FLAG_THRESHOLD


def _check_structure(structure, exists) -> tuple[np.ndarray, np.ndarray, StructureLayout]:
    """Validate structure (n, 2n + 9) and exists (n,); returns (float64 codes, bool exists, layout)."""
    s = np.asarray(structure, dtype=np.float64)
    if s.ndim != 2 or s.shape[1] != 2 * s.shape[0] + 9:
        raise ShapeError(f"structure codes must have shape (n, 2n + 9), got {s.shape}")
    e = _exists_mask(exists)
    if e.shape != (s.shape[0],):
        raise ShapeError(f"exists must have shape ({s.shape[0]},) to match the structure codes, got {e.shape}")
    if not np.all(np.isfinite(s[e])):
        raise ShapeError("structure codes of existing parts hold NaN or infinite values")
    return s, e, StructureLayout(s.shape[0])


def _partner(i: int, candidates: list[int], centers: np.ndarray, planes: dict[int, np.ndarray]) -> int | None:
    """The candidate whose center is nearest to part i's center reflected in i's plane."""
    others = [j for j in candidates if j != i]
    if not others:
        return None
    image = reflect_points(centers[i], planes[i])
    distances = np.linalg.norm(centers[others] - image, axis=1)
    return others[int(np.argmin(distances))]


def symmetric_pairs(structure: np.ndarray, exists: np.ndarray) -> list[MirrorPair]:
    """Mirror pairs among the existing parts flagged symmetric (flag >= 0.5).

    structure: (n, 2n + 9) structure codes (decoded ones welcome); exists: (n,)
    bool. Part i's partner is the other flagged part whose center is nearest to
    i's center reflected in i's plane; only mutual partners pair up, so each
    part is in at most one pair. Per pair: source = lower index; axis = the
    largest component of the two (unit) decoded normals summed in absolute
    value; plane = that axis' unit normal through the midpoint of the two
    centers. Parts with a zero decoded normal get no partner. Sorted by source.
    """
    s, e, lay = _check_structure(structure, exists)
    flagged = [i for i in range(len(s)) if e[i] and s[i, lay.symmetric] >= FLAG_THRESHOLD]
    planes = {i: s[i, lay.plane] for i in flagged if np.linalg.norm(s[i, lay.plane][:3]) >= MIN_NORMAL}
    candidates = sorted(planes)
    centers = s[:, lay.center]
    partner = {i: _partner(i, candidates, centers, planes) for i in candidates}
    pairs = []
    for i in candidates:
        j = partner[i]
        if j is None or j < i or partner.get(j) != i:
            continue
        normals = np.abs(unit_plane(planes[i])[:3]) + np.abs(unit_plane(planes[j])[:3])
        axis = _dominant_axis(normals)
        normal = np.eye(3)[axis]
        midpoint = 0.5 * (centers[i] + centers[j])
        plane = np.append(normal, -normal @ midpoint)
        plane.setflags(write=False)
        pairs.append(MirrorPair(i, j, axis, plane))
    return pairs


def floor_parts(structure: np.ndarray, exists: np.ndarray) -> np.ndarray:
    """(k,) int64 indices of the existing parts that rest on the floor.

    A part rests on the floor when no other existing part supports it (all its
    supported_by entries for existing parts are < 0.5). structure: (n, 2n + 9),
    exists: (n,) bool. For a chair this is normally the four legs.
    """
    s, e, lay = _check_structure(structure, exists)
    supporters = (s[:, lay.supported_by] >= FLAG_THRESHOLD) & e[None, :]
    np.fill_diagonal(supporters, False)
    return np.flatnonzero(e & ~supporters.any(axis=1)).astype(np.int64)


# ---------------------------------------------------------------------------
# Assembly


def _check_parts(part_vertices, exists: np.ndarray, box: TemplateBox | None = None) -> np.ndarray:
    """Validate part vertices (n, N, 3) against exists (n,); returns float64 with absent parts zero."""
    v = np.asarray(part_vertices, dtype=np.float64)
    n = len(exists)
    if v.ndim != 3 or v.shape[0] != n or v.shape[2] != 3:
        raise ShapeError(f"part vertices must have shape ({n}, N, 3), got {v.shape}")
    if box is not None and v.shape[1] != box.num_vertices:
        raise ShapeError(
            f"part vertices must have {box.num_vertices} vertices per part for this template box, got {v.shape[1]}"
        )
    if not exists.any():
        raise ShapeError("a shape needs at least one existing part")
    if not np.all(np.isfinite(v[exists])):
        raise ShapeError("vertices of existing parts hold NaN or infinite coordinates")
    out = np.zeros_like(v)
    out[exists] = v[exists]
    return out


def _floor_gaps(v: np.ndarray, exists: np.ndarray, floor: np.ndarray) -> dict[int, float]:
    ys = v[exists][..., 1]
    lowest, height = float(ys.min()), float(ys.max() - ys.min())
    if height <= 0.0:
        return {int(i): 0.0 for i in floor}
    return {int(i): float((v[i, :, 1].min() - lowest) / height) for i in floor}


def floor_gaps(part_vertices: np.ndarray, exists: np.ndarray, structure: np.ndarray) -> dict[int, float]:
    """How far each floor part stops above the floor, as a fraction of the shape's height.

    part_vertices: (n, N, 3); exists: (n,) bool; structure: (n, 2n + 9).
    Returns {floor part index: (its min y - the shape's min y) / height}, with
    height = max y - min y over the existing parts (all gaps 0 for a flat shape).
    0 for the part that defines the floor.
    """
    _, e, _ = _check_structure(structure, exists)
    v = _check_parts(part_vertices, e)
    return _floor_gaps(v, e, floor_parts(structure, e))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def assemble(
    part_vertices: np.ndarray,
    exists: np.ndarray,
    structure: np.ndarray,
    box: TemplateBox,
    *,
    mirror: bool = True,
    floor: bool = True,
) -> AssembledShape:
    """Make a shape's mirror pairs exact and rest its floor parts on one floor.

    part_vertices: (n, N, 3) world units, template vertex order; exists: (n,)
    bool (or 0 / 1); structure: (n, 2n + 9) structure codes; box: the template
    box (N vertices). With `mirror`, each pair's target becomes its source
    mirrored in the pair's plane. With `floor`, every floor part moves along y
    so its min y equals the median of the floor parts' min y (after
    mirroring). Absent parts come back as zeros. Raises ShapeError for inputs
    of the wrong shape, non-finite existing parts or no existing part.
    """
    s, e, _ = _check_structure(structure, exists)
    v = _check_parts(part_vertices, e, box)
    pairs = tuple(symmetric_pairs(s, e))
    if mirror:
        for pair in pairs:
            v[pair.target] = mirror_part(v[pair.source], pair.plane, box, pair.axis)
    floor_idx = floor_parts(s, e)
    if floor and len(floor_idx):
        lows = v[floor_idx, :, 1].min(axis=1)
        v[floor_idx, :, 1] += (np.median(lows) - lows)[:, None]
    return AssembledShape(_readonly(v), _readonly(e), pairs, _readonly(floor_idx), box)


def merge_parts(part_vertices: np.ndarray, exists: np.ndarray, box: TemplateBox) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate the existing parts (n, N, 3) into one mesh, in part order.

    Returns vertices (k N, 3) float64 and faces (k F, 3) int64 (each part meshed
    with `box.faces`, offset by its position in the merged vertex array).
    """
    e = _exists_mask(exists)
    v = _check_parts(part_vertices, e, box)
    parts = np.flatnonzero(e)
    faces = box.faces[None] + (np.arange(len(parts)) * box.num_vertices)[:, None, None]
    return v[parts].reshape(-1, 3), faces.reshape(-1, 3).astype(np.int64)


def mirror_sources(pairs: Sequence[MirrorPair], exists: np.ndarray) -> dict[int, int]:
    """Target part -> source part of every mirror pair whose two parts exist (exists (n,) bool): the
    parts that may take their partner's texture."""
    return {p.target: p.source for p in pairs if exists[p.target] and exists[p.source]}
