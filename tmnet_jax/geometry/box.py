"""The template box mesh and its unfolded cross-shaped UV atlas.

Conventions (used everywhere in tmnet-jax):

- The template is the surface of the unit cube [0, 1]^3 sampled on a lattice of
  `grid = (nx, ny, nz)` vertices per box edge, each quad split into two
  triangles (outward-facing, counter-clockwise seen from outside), shared
  vertices welded. y is up, +z is the front.
- The atlas of a part is `3l` rows x `4l` columns. Six blocks are used, one per
  box face (the *patches*), at the block origins (row, col) of docs/representation.md#atlas-layout:

      patch 0  top    (+y)  origin (0,  l)
      patch 1  left   (-x)  origin (l,  0)
      patch 2  front  (+z)  origin (l,  l)
      patch 3  right  (+x)  origin (l,  2l)
      patch 4  back   (-z)  origin (l,  3l)
      patch 5  bottom (-y)  origin (2l, l)

  Each patch is seen from outside the box with rows going down. Neighbouring
  blocks of the cross share their box edge, so the texture is continuous across
  them; the other edges are the seams listed by `seam_table`.
- Texel coordinates are (column, row) in texel units: texel (r, c) covers
  [c, c + 1) x [r, r + 1). Image / glTF UVs are `u = col / 4l`, `v = 1 - row / 3l`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.categories import get_category

PATCH_NAMES = ("top", "left", "front", "right", "back", "bottom")
NUM_PATCHES = 6
SIDES = ("top", "bottom", "left", "right")

# Block origin of each patch, in units of l: (row, col).
_PATCH_BLOCKS = ((0, 1), (1, 0), (1, 1), (1, 2), (1, 3), (2, 1))

# For each patch: the 3-D point of patch coordinates (s, t) in [0, 1]^2 (s along
# columns, t down the rows), written as (axis, flip) per output coordinate x, y, z:
# axis "s", "t" or a constant 0 / 1, flip meaning 1 - value.
_PATCH_MAPS = (
    (("s", False), (1, None), ("t", False)),  # top:    (s, 1, t)
    ((0, None), ("t", True), ("s", False)),  # left:   (0, 1-t, s)
    (("s", False), ("t", True), (1, None)),  # front:  (s, 1-t, 1)
    ((1, None), ("t", True), ("s", True)),  # right:  (1, 1-t, 1-s)
    (("s", True), ("t", True), (0, None)),  # back:   (1-s, 1-t, 0)
    (("s", False), (0, None), ("t", True)),  # bottom: (s, 0, 1-t)
)


def patch_origins(l: int = 256) -> tuple[tuple[int, int], ...]:
    """Atlas (row, col) of each patch's top-left texel for patch size l."""
    return tuple((r * l, c * l) for r, c in _PATCH_BLOCKS)


def patch_point(patch: int, s: np.ndarray, t: np.ndarray) -> np.ndarray:
    """3-D points in [0,1]^3 of patch coordinates (s, t) in [0,1]; returns (..., 3)."""
    s = np.asarray(s, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    s, t = np.broadcast_arrays(s, t)
    out = []
    for source, flip in _PATCH_MAPS[patch]:
        if source == "s":
            value = 1.0 - s if flip else s
        elif source == "t":
            value = 1.0 - t if flip else t
        else:
            value = np.full_like(s, float(source))
        out.append(value)
    return np.stack(out, axis=-1)


def _patch_axes(patch: int) -> tuple[int, int]:
    """The 3-D axes that patch coordinates s and t run along."""
    maps = _PATCH_MAPS[patch]
    return (
        next(i for i, (src, _) in enumerate(maps) if src == "s"),
        next(i for i, (src, _) in enumerate(maps) if src == "t"),
    )


@dataclass(frozen=True, eq=False)
class TemplateBox:
    """A category's template box and its atlas layout (arrays are read-only).

    vertices: (N, 3) float64 in [0, 1]^3. faces: (F, 3) int64, outward CCW.
    uv: (F, 3, 2) float64 texel coordinates (col, row) of each face corner.
    face_patch: (F,) int64, the patch (box face) each triangle lies on.
    lattice: (N, 3) int64 lattice coordinates (vertex = lattice / (grid - 1)).
    atlas_shape: (3l, 4l). patch_origins: six (row, col) pairs.
    """

    category: str
    grid: tuple[int, int, int]
    l: int
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    face_patch: np.ndarray
    lattice: np.ndarray

    @property
    def atlas_shape(self) -> tuple[int, int]:
        return (3 * self.l, 4 * self.l)

    @property
    def patch_origins(self) -> tuple[tuple[int, int], ...]:
        return patch_origins(self.l)

    @property
    def num_vertices(self) -> int:
        return len(self.vertices)

    def patch_vertex_grid(self, patch: int) -> np.ndarray:
        """(nt, ns) vertex indices of a patch's lattice: row k = patch coordinate t = k/(nt-1), column = s."""
        return _patch_vertex_grid(self, patch)

    def uv_split(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Topology with one vertex per (vertex, texture coordinate) pair, for export and rendering.

        Returns (vertex_index (M,), uv (M, 2) normalised glTF UVs, faces (F, 3) into the M
        split vertices). Vertices are duplicated only along the atlas cuts.
        """
        return _uv_split(self)

    def uv_normalized(self) -> np.ndarray:
        """(F, 3, 2) glTF/OBJ texture coordinates in [0, 1] (v up)."""
        h, w = self.atlas_shape
        out = np.empty_like(self.uv)
        out[..., 0] = self.uv[..., 0] / w
        out[..., 1] = 1.0 - self.uv[..., 1] / h
        return out


@lru_cache(maxsize=None)
def _patch_vertex_grid(box: "TemplateBox", patch: int) -> np.ndarray:
    axis_s, axis_t = _patch_axes(patch)
    g = np.array(box.grid)
    ns, nt = box.grid[axis_s], box.grid[axis_t]
    ss, tt = np.meshgrid(np.linspace(0.0, 1.0, ns), np.linspace(0.0, 1.0, nt))
    lattice = np.rint(patch_point(patch, ss, tt) * (g - 1)).astype(np.int64)
    key = lambda lat: (lat[..., 0] * g[1] + lat[..., 1]) * g[2] + lat[..., 2]  # noqa: E731
    order = np.argsort(key(box.lattice))
    grid = order[np.searchsorted(key(box.lattice)[order], key(lattice))]
    return _readonly(grid)


@lru_cache(maxsize=None)
def _uv_split(box: "TemplateBox") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    corners_v = box.faces.reshape(-1)
    corners_uv = box.uv_normalized().reshape(-1, 2)
    keys = np.concatenate([corners_v[:, None].astype(np.float64), np.round(corners_uv, 9)], axis=1)
    unique, inverse = np.unique(keys, axis=0, return_inverse=True)
    return (
        _readonly(unique[:, 0].astype(np.int64)),
        _readonly(unique[:, 1:]),
        _readonly(inverse.reshape(-1, 3).astype(np.int64)),
    )


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


@lru_cache(maxsize=None)
def box_for_grid(grid: tuple[int, int, int], l: int = 256, category: str = "") -> TemplateBox:
    """Build the template box for a lattice `grid` (vertices per edge along x, y, z)."""
    grid = tuple(int(g) for g in grid)
    if len(grid) != 3 or min(grid) < 2:
        raise ShapeError(f"box grid must be three integers >= 2, got {grid}")
    if int(l) < 2:
        raise ShapeError(f"atlas patch size l must be >= 2, got {l}")
    l = int(l)
    g = np.array(grid)
    all_lattice, all_faces, all_uv, all_patch = [], [], [], []
    offset = 0
    for p in range(NUM_PATCHES):
        axis_s, axis_t = _patch_axes(p)
        ns, nt = grid[axis_s], grid[axis_t]
        s = np.linspace(0.0, 1.0, ns)
        t = np.linspace(0.0, 1.0, nt)
        ss, tt = np.meshgrid(s, t)  # (nt, ns): row index = t, column index = s
        points = patch_point(p, ss, tt).reshape(-1, 3)
        all_lattice.append(np.rint(points * (g - 1)).astype(np.int64))
        idx = np.arange(ns * nt).reshape(nt, ns) + offset
        tl, tr = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        bl, br = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        # Counter-clockwise seen from outside: bottom-left -> bottom-right -> top-right.
        tris = np.concatenate([np.stack([bl, br, tr], 1), np.stack([bl, tr, tl], 1)])
        all_faces.append(tris)
        r0, c0 = patch_origins(l)[p]
        texel = np.stack([c0 + ss.ravel() * l, r0 + tt.ravel() * l], axis=1)
        all_uv.append(texel[tris - offset])
        all_patch.append(np.full(len(tris), p, dtype=np.int64))
        offset += ns * nt
    lattice = np.concatenate(all_lattice)
    unique, inverse = np.unique(lattice, axis=0, return_inverse=True)
    faces = inverse.reshape(-1)[np.concatenate(all_faces)]
    vertices = unique / (g - 1)
    return TemplateBox(
        category=category,
        grid=grid,
        l=l,
        vertices=_readonly(vertices.astype(np.float64)),
        faces=_readonly(faces.astype(np.int64)),
        uv=_readonly(np.concatenate(all_uv).astype(np.float64)),
        face_patch=_readonly(np.concatenate(all_patch)),
        lattice=_readonly(unique.astype(np.int64)),
    )


def template_box(category: str, l: int = 256) -> TemplateBox:
    """The template box of a category (chair, table, car, plane) with atlas patch size l.

    Returns a cached TemplateBox: vertices (N, 3) in [0, 1]^3, faces (F, 3),
    uv (F, 3, 2) texel coordinates, atlas_shape (3l, 4l), patch_origins.
    """
    cat = get_category(category)
    return box_for_grid(cat.grid, int(l), cat.name)


# ---------------------------------------------------------------------------
# Atlas <-> patches


def atlas_to_patches(atlas: np.ndarray, l: int | None = None) -> np.ndarray:
    """Cut an atlas (..., 3l, 4l, C) into its six patches (..., 6, l, l, C)."""
    atlas = np.asarray(atlas)
    h, w = atlas.shape[-3], atlas.shape[-2]
    if l is None:
        l = w // 4
    if (h, w) != (3 * l, 4 * l):
        raise ShapeError(f"atlas must be {3 * l} x {4 * l} texels for l={l}, got {h} x {w}")
    patches = [atlas[..., r : r + l, c : c + l, :] for r, c in patch_origins(l)]
    return np.stack(patches, axis=-4)


def patches_to_atlas(patches: np.ndarray, fill: float | int = 0) -> np.ndarray:
    """Assemble six patches (..., 6, l, l, C) into an atlas (..., 3l, 4l, C).

    Texels outside the six blocks get `fill`.
    """
    patches = np.asarray(patches)
    if patches.ndim < 4 or patches.shape[-4] != NUM_PATCHES or patches.shape[-3] != patches.shape[-2]:
        raise ShapeError(f"patches must have shape (..., 6, l, l, C), got {patches.shape}")
    l = patches.shape[-2]
    lead = patches.shape[:-4]
    atlas = np.full(lead + (3 * l, 4 * l, patches.shape[-1]), fill, dtype=patches.dtype)
    for p, (r, c) in enumerate(patch_origins(l)):
        atlas[..., r : r + l, c : c + l, :] = patches[..., p, :, :, :]
    return atlas


# ---------------------------------------------------------------------------
# Seams


@dataclass(frozen=True)
class BorderRun:
    """One border of a patch as a run of l texels.

    side: top / bottom (a row, texels in increasing column order) or left /
    right (a column, texels in increasing row order).
    """

    patch: int
    side: str

    def texels(self, l: int) -> np.ndarray:
        """(l, 2) (row, col) of the run's texels inside the patch, in run order."""
        k = np.arange(l)
        if self.side == "top":
            return np.stack([np.zeros_like(k), k], 1)
        if self.side == "bottom":
            return np.stack([np.full_like(k, l - 1), k], 1)
        if self.side == "left":
            return np.stack([k, np.zeros_like(k)], 1)
        return np.stack([k, np.full_like(k, l - 1)], 1)

    def endpoints(self) -> np.ndarray:
        """(2, 3) 3-D start and end of the run on the unit box."""
        if self.side in ("top", "bottom"):
            t = 0.0 if self.side == "top" else 1.0
            return patch_point(self.patch, np.array([0.0, 1.0]), np.array([t, t]))
        s = 0.0 if self.side == "left" else 1.0
        return patch_point(self.patch, np.array([s, s]), np.array([0.0, 1.0]))


@dataclass(frozen=True)
class Seam:
    """A box edge seen by two patch borders.

    Texel k of run `a` images the same 3-D point as texel k of run `b`, or
    texel l-1-k of `b` when `flip` is true. `adjacent` is true when the two
    blocks touch in the atlas (the texture is continuous there by layout).
    `edge`: (2, 3) endpoints of the box edge, in `a`'s run direction.
    """

    a: BorderRun
    b: BorderRun
    flip: bool
    adjacent: bool
    edge: tuple[tuple[float, ...], tuple[float, ...]]


def _blocks_touch(a: BorderRun, b: BorderRun) -> bool:
    (ra, ca), (rb, cb) = _PATCH_BLOCKS[a.patch], _PATCH_BLOCKS[b.patch]
    pairs = {
        ("right", "left"): (0, 1),
        ("left", "right"): (0, -1),
        ("bottom", "top"): (1, 0),
        ("top", "bottom"): (-1, 0),
    }
    delta = pairs.get((a.side, b.side))
    return delta is not None and (rb - ra, cb - ca) == delta


@lru_cache(maxsize=1)
def seam_table() -> tuple[Seam, ...]:
    """The 12 box edges, each with the two patch-border texel runs that image it."""
    runs = [BorderRun(p, side) for p in range(NUM_PATCHES) for side in SIDES]
    seams: list[Seam] = []
    used: set[int] = set()
    for i, a in enumerate(runs):
        if i in used:
            continue
        ea = a.endpoints()
        for j in range(i + 1, len(runs)):
            if j in used:
                continue
            eb = runs[j].endpoints()
            if np.allclose(ea, eb):
                flip = False
            elif np.allclose(ea, eb[::-1]):
                flip = True
            else:
                continue
            b = runs[j]
            seams.append(Seam(a, b, flip, _blocks_touch(a, b), (tuple(ea[0]), tuple(ea[1]))))
            used.update((i, j))
            break
    assert len(seams) == 12, "every box edge must appear on exactly two patch borders"
    return tuple(seams)


@lru_cache(maxsize=None)
def seam_texel_indices(l: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat texel indices (12, l) into patches reshaped to (..., 6*l*l, C).

    Returns (idx_a, idx_b): texel idx_a[e, k] and idx_b[e, k] image the same 3-D
    point of box edge e. Works for NumPy and JAX arrays alike:
    `flat = patches.reshape(*lead, 6 * l * l, C); flat[..., idx_a, :]`.
    """
    idx_a, idx_b = [], []
    for seam in seam_table():
        ta = seam.a.texels(l)
        tb = seam.b.texels(l)
        if seam.flip:
            tb = tb[::-1]
        idx_a.append(seam.a.patch * l * l + ta[:, 0] * l + ta[:, 1])
        idx_b.append(seam.b.patch * l * l + tb[:, 0] * l + tb[:, 1])
    return _readonly(np.stack(idx_a)), _readonly(np.stack(idx_b))


def seam_borders(patches: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Border texels of both sides of every seam: two arrays (..., 12, l, C)."""
    patches = np.asarray(patches)
    l = patches.shape[-2]
    flat = patches.reshape(patches.shape[:-4] + (NUM_PATCHES * l * l, patches.shape[-1]))
    idx_a, idx_b = seam_texel_indices(l)
    return flat[..., idx_a, :], flat[..., idx_b, :]


def transparent_fraction(patches: np.ndarray) -> float:
    """Share of texels with alpha 0 in uint8 RGBA patches (..., l, l, 4): how much of a part is holes (0 for RGB
    patches (..., l, l, 3), which have none)."""
    patches = np.asarray(patches)
    return float((patches[..., 3] == 0).mean()) if patches.shape[-1] == 4 else 0.0


def seam_consistency(patches: np.ndarray) -> float:
    """Mean absolute difference over the 12 seam border pairs (input units)."""
    a, b = seam_borders(np.asarray(patches, dtype=np.float64))
    return float(np.mean(np.abs(a - b)))


def texels_to_unit(texels: np.ndarray) -> np.ndarray:
    """uint8 texels (..., C) -> float32 in [-1, 1], the range the TextureVAE reads and writes."""
    return np.asarray(texels).astype(np.float32) / 127.5 - 1.0


def texels_to_uint8(values) -> np.ndarray:
    """Texels (..., C) in [-1, 1] -> uint8; with four channels alpha is thresholded at 0 (0 or 255)."""
    values = np.asarray(values)
    out = np.clip(np.rint((values + 1.0) * 127.5), 0, 255).astype(np.uint8)
    if out.shape[-1] == 4:
        out[..., 3] = np.where(values[..., 3] > 0.0, 255, 0)
    return out
