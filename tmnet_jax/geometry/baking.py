"""Texture baking (docs/representation.md#texture-baking): the RGBA atlas of a registered box.

For every texel of the six used atlas blocks: its point on the registered box
(texel center -> triangle of the patch grid -> barycentric -> registered
vertex positions), the closest point of the part's surface (libigl AABB), and
the color there (texture at the interpolated UV, vertex color or material
color). Alpha is 1 where the part's surface lies within `alpha_threshold` x
the part's bounding-box diagonal (and the source's own alpha is >= 0.5), else
0. Where the part alone misses, the whole shape's surface is tried (segmented
parts often lose a sliver to their neighbour). Colors of alpha-0 texels are
filled from the nearest opaque texel of the same patch, so that filtering and
the TextureVAE see no dark fringes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from tmnet_jax.geometry.box import NUM_PATCHES, TemplateBox, patches_to_atlas
from tmnet_jax.geometry.metrics import SurfaceDistance
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.geometry.topology import vertex_normals


@dataclass(frozen=True)
class BakeConfig:
    """Baking settings.

    l: patch size in texels (atlas = 3l x 4l).
    alpha_threshold: a texel is opaque when a surface lies within this fraction
        of the part's bounding-box diagonal.
    use_shape_fallback: try the whole shape's surface where the part misses.
    fill_transparent: give alpha-0 texels the color of the nearest opaque texel.
    """

    l: int = 256
    alpha_threshold: float = 0.02
    use_shape_fallback: bool = True
    fill_transparent: bool = True


def _texel_barycentrics(box: TemplateBox, patch: int, l: int) -> tuple[np.ndarray, np.ndarray]:
    """For every texel center of a patch: the 3 vertex indices (l*l, 3) of the box
    triangle under it and its barycentric coordinates (l*l, 3), rows first."""
    grid = box.patch_vertex_grid(patch)  # (nt, ns)
    nt, ns = grid.shape
    centers = (np.arange(l) + 0.5) / l
    s, t = np.meshgrid(centers, centers)  # (l, l): row = t, column = s
    x = s.ravel() * (ns - 1)
    y = t.ravel() * (nt - 1)
    i = np.minimum(np.floor(x).astype(np.int64), ns - 2)
    j = np.minimum(np.floor(y).astype(np.int64), nt - 2)
    a, b = x - i, y - j  # position inside the cell: a to the right, b down
    tl, tr = grid[j, i], grid[j, i + 1]
    bl, br = grid[j + 1, i], grid[j + 1, i + 1]
    # The cell is split along bl-tr (see box.py): lower-right triangle (bl, br, tr) where a + b >= 1.
    lower = a + b >= 1.0
    corners = np.where(lower[:, None], np.stack([bl, br, tr], 1), np.stack([bl, tr, tl], 1))
    bary_lower = np.stack([1.0 - a, a + b - 1.0, 1.0 - b], 1)
    bary_upper = np.stack([b, a, 1.0 - a - b], 1)
    return corners, np.where(lower[:, None], bary_lower, bary_upper)


def texel_points(box_vertices: np.ndarray, box: TemplateBox, l: int, with_normals: bool = False):
    """3-D point of every patch texel on the registered box (6, l, l, 3); with
    `with_normals`, also the interpolated unit box normals (6, l, l, 3)."""
    v = np.asarray(box_vertices, dtype=np.float64)
    normals = vertex_normals(v, np.asarray(box.faces)) if with_normals else None
    points, out_normals = [], []
    for p in range(NUM_PATCHES):
        corners, bary = _texel_barycentrics(box, p, l)
        points.append(np.einsum("mk,mkc->mc", bary, v[corners]))
        if with_normals:
            n = np.einsum("mk,mkc->mc", bary, normals[corners])
            out_normals.append(n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300))
    points = np.stack(points).reshape(6, l, l, 3)
    return (points, np.stack(out_normals).reshape(6, l, l, 3)) if with_normals else points


class _SurfaceQuery(SurfaceDistance):
    """Closest points and their colors on one textured mesh."""

    def __init__(self, mesh: TexturedMesh):
        super().__init__(mesh.vertices, mesh.faces)
        self.mesh = mesh

    def colors(self, face: np.ndarray, points: np.ndarray) -> np.ndarray:
        """RGBA (M, 4) at surface points (M, 3) lying on faces (M,)."""
        import igl

        tri = self.v[self.f[face]]
        bary = igl.barycentric_coordinates(
            np.ascontiguousarray(points),
            np.ascontiguousarray(tri[:, 0]),
            np.ascontiguousarray(tri[:, 1]),
            np.ascontiguousarray(tri[:, 2]),
        )
        bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, 1.0)
        bary /= np.maximum(bary.sum(1, keepdims=True), 1e-300)
        return self.mesh.color_at(face, bary)


def _fill_from_nearest(patches: np.ndarray) -> np.ndarray:
    """Copy RGB of the nearest opaque texel into alpha-0 texels, patch by patch (in place)."""
    for p in range(NUM_PATCHES):
        opaque = patches[p, :, :, 3] > 0
        if opaque.all() or not opaque.any():
            continue
        _, (rows, cols) = ndimage.distance_transform_edt(~opaque, return_indices=True)
        patches[p, :, :, :3] = patches[p, rows, cols, :3]
    return patches


def bake_patches(
    box_vertices: np.ndarray,
    box: TemplateBox,
    part: TexturedMesh,
    shape: TexturedMesh | None = None,
    config: BakeConfig = BakeConfig(),
) -> np.ndarray:
    """Bake a part onto its registered box: six RGBA patches (6, l, l, 4) uint8."""
    l = config.l
    points = texel_points(box_vertices, box, l)
    flat = points.reshape(-1, 3)
    diag = float(np.linalg.norm(part.vertices.max(0) - part.vertices.min(0)))
    threshold = config.alpha_threshold * diag
    query = _SurfaceQuery(part)
    dist, face, closest = query.closest(flat)
    near = dist <= threshold
    rgba = np.zeros((len(flat), 4))
    # Colors only where a surface is near: the other texels become transparent and
    # are filled from their opaque neighbours below.
    rgba[near] = query.colors(face[near], closest[near])
    if config.use_shape_fallback and shape is not None and not near.all():
        miss = np.flatnonzero(~near)
        s_query = _SurfaceQuery(shape)
        s_dist, s_face, s_closest = s_query.closest(flat[miss])
        hit = s_dist <= threshold
        rgba[miss[hit]] = s_query.colors(s_face[hit], s_closest[hit])
        near[miss[hit]] = True
    alpha = near & (rgba[:, 3] >= 0.5)
    rgba[:, 3] = alpha.astype(np.float64)
    patches = np.round(rgba.reshape(6, l, l, 4) * 255.0).astype(np.uint8)
    if config.fill_transparent:
        _fill_from_nearest(patches)
    return patches


def bake_atlas(
    box_vertices,
    box: TemplateBox,
    part: TexturedMesh,
    shape: TexturedMesh | None = None,
    config: BakeConfig = BakeConfig(),
) -> np.ndarray:
    """Bake a part into a full atlas (3l, 4l, 4) uint8 (unused blocks transparent black)."""
    return patches_to_atlas(bake_patches(box_vertices, box, part, shape, config), fill=0)
