"""One-piece furniture for the labelling and import tests, built as welded voxel surfaces (a chair whose seat,
back and legs are one connected piece; a table whose top and legs are one piece, optionally with stretchers)."""

import numpy as np

from tmnet_jax.geometry.textured import Material, TexturedMesh


def voxel_mesh(occupied: np.ndarray, voxel: float, materials_of=None) -> TexturedMesh:
    """The welded boundary surface of an occupancy grid (X, Y, Z) bool, voxels of `voxel` metres, centred in x and
    z and standing on y = 0: one connected piece where the voxels touch by faces. UVs are (x, z) of each
    vertex; materials_of(voxel index (3,)) -> 0 or 1 picks each face's material (a textured one and a plain one)."""
    index: dict[tuple, int] = {}
    faces, face_material = [], []

    def vertex(p):
        return index.setdefault(tuple(p), len(index))

    steps = np.eye(3, dtype=int)
    for cell in zip(*np.nonzero(occupied)):
        cell = np.array(cell)
        for axis in range(3):
            for side in (0, 1):
                n = cell + (2 * side - 1) * steps[axis]
                inside = all(0 <= n[k] < occupied.shape[k] for k in range(3)) and occupied[tuple(n)]
                if inside:
                    continue
                u, v = steps[(axis + 1) % 3], steps[(axis + 2) % 3]
                base = cell + side * steps[axis]
                quad = [vertex(base), vertex(base + u), vertex(base + u + v), vertex(base + v)]
                if side == 0:
                    quad = quad[::-1]
                faces += [[quad[0], quad[1], quad[2]], [quad[0], quad[2], quad[3]]]
                face_material += [materials_of(cell) if materials_of else 0] * 2
    grid = np.array(sorted(index, key=index.get), dtype=np.float64) * voxel
    grid -= [0.5 * (grid[:, 0].min() + grid[:, 0].max()), 0.0, 0.5 * (grid[:, 2].min() + grid[:, 2].max())]
    image = np.zeros((4, 4, 4), np.uint8)
    image[..., 0], image[..., 3] = 200, 255
    materials = (Material("wood", np.ones(4), image), Material("metal", np.array([0.2, 0.2, 0.2, 1.0])))
    uv = grid[:, [0, 2]] - grid[:, [0, 2]].min(0)
    return TexturedMesh(grid, np.array(faces), materials, np.array(face_material), uv=uv, source="voxels")


def one_piece_chair() -> TexturedMesh:
    """A 10 x 18 x 10 voxel chair (5 cm voxels, 0.9 m high): legs 0..8, a seat slab 8..10, a back 10..18 at the
    rear; every part touches the next, so the whole chair is one piece. The back's voxels use material 1."""
    g = np.zeros((10, 18, 10), bool)
    for x in (0, 9):
        for z in (0, 9):
            g[x, 0:8, z] = True
    g[:, 8:10, :] = True
    g[:, 10:18, 0:2] = True
    return voxel_mesh(g, 0.05, lambda c: int(c[1] >= 10))


def one_piece_table(stretchers: bool = False) -> TexturedMesh:
    """A 20 x 15 x 12 voxel table (5 cm voxels, 0.75 m high): a top slab 13..15 on four corner legs, one piece;
    with `stretchers`, rails near the floor join the legs into one frame."""
    g = np.zeros((20, 15, 12), bool)
    for x in (0, 19):
        for z in (0, 11):
            g[x, 0:13, z] = True
    g[:, 13:15, :] = True
    if stretchers:
        g[:, 2, 0] = g[:, 2, 11] = g[0, 2, :] = g[19, 2, :] = True
    return voxel_mesh(g, 0.05)
