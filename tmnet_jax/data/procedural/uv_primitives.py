"""Mesh primitives with texture coordinates in world units (for the procedural data set).

UVs are positions divided by `tile` (metres per texture repeat), so a texture
keeps one scale across parts and wraps. On each box face the v axis (the
texture's rows) runs along the face's longer side, so wood grain follows the
board. Every builder returns (vertices (N, 3), faces (F, 3), uv (N, 2)).
"""

from __future__ import annotations

import numpy as np

from tmnet_jax.data.procedural.meshing import grid_faces

MeshUV = tuple[np.ndarray, np.ndarray, np.ndarray]


def box(extents, center=(0.0, 0.0, 0.0), tile: float = 0.3, cell: float = 0.03) -> MeshUV:
    """An axis-aligned box, each face its own grid of cells no larger than `cell` metres."""
    ext = np.asarray(extents, dtype=np.float64)
    c = np.asarray(center, dtype=np.float64)
    vertices, faces, uvs = [], [], []
    offset = 0
    for axis in range(3):
        a1, a2 = [k for k in range(3) if k != axis]
        n1 = max(2, int(np.ceil(ext[a1] / cell)) + 1)
        n2 = max(2, int(np.ceil(ext[a2] / cell)) + 1)
        g1, g2 = np.meshgrid(np.linspace(-0.5, 0.5, n1) * ext[a1], np.linspace(-0.5, 0.5, n2) * ext[a2])
        for sign in (-1.0, 1.0):
            v = np.zeros((g1.size, 3))
            v[:, a1], v[:, a2] = g1.ravel(), g2.ravel()
            v[:, axis] = sign * 0.5 * ext[axis]
            # the grid winds counter-clockwise around a1 x a2; flip it where that points inwards
            outward_if_unflipped = np.cross(np.eye(3)[a1], np.eye(3)[a2])[axis] * sign > 0
            vertices.append(v + c)
            faces.append(grid_faces(n2, n1, offset, flip=not outward_if_unflipped))
            along_u, along_v = (g1, g2) if ext[a2] >= ext[a1] else (g2, g1)
            uvs.append(np.stack([along_u.ravel(), along_v.ravel()], 1) / tile)
            offset += g1.size
    return np.concatenate(vertices), np.concatenate(faces), np.concatenate(uvs)


def tapered_cylinder(
    radius_bottom: float,
    radius_top: float,
    height: float,
    center=(0.0, 0.0, 0.0),
    sections: int = 24,
    rings: int = 12,
    tile: float = 0.3,
) -> MeshUV:
    """A closed cylinder along y (a round leg), radius changing linearly from bottom to top."""
    c = np.asarray(center, dtype=np.float64)
    angles = np.linspace(0.0, 2.0 * np.pi, sections + 1)  # seam duplicated for the UVs
    ys = np.linspace(-0.5, 0.5, rings + 1) * height
    radius = radius_bottom + (radius_top - radius_bottom) * (ys / height + 0.5)
    aa, yy = np.meshgrid(angles, ys)
    rr = np.broadcast_to(radius[:, None], aa.shape)
    side = np.stack([rr * np.sin(aa), yy, rr * np.cos(aa)], -1).reshape(-1, 3)
    mean_r = 0.5 * (radius_bottom + radius_top)
    side_uv = np.stack([aa.ravel() * mean_r, yy.ravel()], 1) / tile
    faces = [grid_faces(rings + 1, sections + 1, 0, flip=False)]
    vertices, uvs = [side], [side_uv]
    offset = len(side)
    for y, r, up in ((-0.5 * height, radius_bottom, False), (0.5 * height, radius_top, True)):
        ring = np.stack([r * np.sin(angles[:-1]), np.full(sections, y), r * np.cos(angles[:-1])], 1)
        cap = np.vstack([[0.0, y, 0.0], ring])
        k = np.arange(sections)
        tri = np.stack([np.zeros(sections, int), 1 + k, 1 + (k + 1) % sections], 1)
        faces.append((tri if up else tri[:, ::-1]) + offset)
        vertices.append(cap)
        uvs.append(cap[:, [0, 2]] / tile)
        offset += len(cap)
    return np.concatenate(vertices) + c, np.concatenate(faces), np.concatenate(uvs)


def merge(*meshes: MeshUV) -> MeshUV:
    """Concatenate meshes with UVs into one."""
    vs, fs, us, off = [], [], [], 0
    for v, f, u in meshes:
        vs.append(v)
        fs.append(f + off)
        us.append(u)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs), np.concatenate(us)


def taper_xz(mesh: MeshUV, factor_top: float, y0: float, y1: float, center_xz=(0.0, 0.0)) -> MeshUV:
    """Scale x and z about `center_xz` linearly in y: by 1 at y0 and by `factor_top` at y1 (y0 > y1 allowed)."""
    v, f, u = mesh
    v = v.copy()
    t = np.clip((v[:, 1] - y0) / (y1 - y0), 0.0, 1.0)
    s = 1.0 + (factor_top - 1.0) * t
    v[:, 0] = center_xz[0] + (v[:, 0] - center_xz[0]) * s
    v[:, 2] = center_xz[1] + (v[:, 2] - center_xz[1]) * s
    return v, f, u


def bend_z(mesh: MeshUV, sag: float, half_width: float, x0: float = 0.0) -> MeshUV:
    """Bend backwards in z along x: z -= sag * ((x - x0) / half_width)^2 (a curved chair back)."""
    v, f, u = mesh
    v = v.copy()
    v[:, 2] -= sag * ((v[:, 0] - x0) / half_width) ** 2
    return v, f, u


def tilt_x(mesh: MeshUV, degrees: float, pivot) -> MeshUV:
    """Rotate about the x axis through `pivot` (positive tips the top backwards, to -z)."""
    v, f, u = mesh
    a = np.deg2rad(degrees)
    rot = np.array([[1, 0, 0], [0, np.cos(a), np.sin(a)], [0, -np.sin(a), np.cos(a)]])
    p = np.asarray(pivot, dtype=np.float64)
    return (v - p) @ rot.T + p, f, u
