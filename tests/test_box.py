import numpy as np
import pytest
import trimesh

from tmnet_jax.errors import ShapeError, UnknownCategoryError
from tmnet_jax.geometry.box import (
    PATCH_NAMES,
    atlas_to_patches,
    box_for_grid,
    patch_origins,
    patch_point,
    patches_to_atlas,
    seam_borders,
    seam_consistency,
    seam_table,
    seam_texel_indices,
    template_box,
)

COUNTS = {"chair": (2168, 4332), "table": (2168, 4332), "car": (9602, 19200), "plane": (3632, 7260)}


@pytest.mark.parametrize("category", sorted(COUNTS))
def test_template_counts_and_closed_outward_surface(category):
    box = template_box(category)
    assert (len(box.vertices), len(box.faces)) == COUNTS[category]
    assert box.vertices.min() == 0.0 and box.vertices.max() == 1.0
    mesh = trimesh.Trimesh(box.vertices, box.faces, process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(1.0)  # positive: faces point outwards
    # every vertex lies on the surface of the unit cube
    on_face = np.isclose(box.vertices, 0.0) | np.isclose(box.vertices, 1.0)
    assert on_face.any(axis=1).all()


def test_template_is_cached_and_read_only():
    box = template_box("chair")
    assert template_box("chair") is box
    with pytest.raises(ValueError):
        box.vertices[0, 0] = 3.0


def test_unknown_category_and_bad_grid():
    with pytest.raises(UnknownCategoryError, match="sofa"):
        template_box("sofa")
    with pytest.raises(ShapeError):
        box_for_grid((1, 4, 4))


@pytest.mark.parametrize("l", [64, 256])
def test_atlas_layout(l):
    box = template_box("chair", l=l)
    assert box.atlas_shape == (3 * l, 4 * l)
    assert box.patch_origins == ((0, l), (l, 0), (l, l), (l, 2 * l), (l, 3 * l), (2 * l, l))
    assert patch_origins(256) == tuple(zip([0, 256, 256, 256, 256, 512], [256, 0, 256, 512, 768, 256]))


@pytest.mark.parametrize("category", ["chair", "plane"])
def test_uv_of_every_corner_images_its_vertex(category):
    """Each face corner's texel coordinate, read back through its patch, gives the corner's 3-D position."""
    box = template_box(category, l=128)
    assert box.uv.shape == (len(box.faces), 3, 2)
    l = box.l
    for p in range(6):
        r0, c0 = box.patch_origins[p]
        sel = box.face_patch == p
        uv = box.uv[sel]
        assert (uv[..., 0] >= c0).all() and (uv[..., 0] <= c0 + l).all()
        assert (uv[..., 1] >= r0).all() and (uv[..., 1] <= r0 + l).all()
        s = (uv[..., 0] - c0) / l
        t = (uv[..., 1] - r0) / l
        np.testing.assert_allclose(patch_point(p, s, t), box.vertices[box.faces[sel]], atol=1e-12)


def test_each_patch_is_one_box_face_seen_from_outside():
    box = template_box("chair")
    mesh = trimesh.Trimesh(box.vertices, box.faces, process=False)
    expected_normals = {
        "top": (0, 1, 0),
        "left": (-1, 0, 0),
        "front": (0, 0, 1),
        "right": (1, 0, 0),
        "back": (0, 0, -1),
        "bottom": (0, -1, 0),
    }
    for p, name in enumerate(PATCH_NAMES):
        normals = mesh.face_normals[box.face_patch == p]
        np.testing.assert_allclose(normals, np.broadcast_to(expected_normals[name], normals.shape), atol=1e-12)


def test_atlas_patch_round_trip():
    rng = np.random.default_rng(0)
    l = 32
    patches = rng.random((2, 6, l, l, 4))
    atlas = patches_to_atlas(patches, fill=-1.0)
    assert atlas.shape == (2, 3 * l, 4 * l, 4)
    np.testing.assert_array_equal(atlas_to_patches(atlas), patches)
    used = np.zeros((3, 4), bool)
    for r, c in patch_origins(1):
        used[r, c] = True
    for r in range(3):
        for c in range(4):
            if not used[r, c]:
                assert (atlas[:, r * l : (r + 1) * l, c * l : (c + 1) * l] == -1.0).all()
    with pytest.raises(ShapeError):
        atlas_to_patches(np.zeros((100, 100, 4)), l=32)


def test_seam_table_covers_every_border_once():
    seams = seam_table()
    assert len(seams) == 12
    runs = [(s.a.patch, s.a.side) for s in seams] + [(s.b.patch, s.b.side) for s in seams]
    assert len(set(runs)) == 24  # all 6 x 4 patch borders, each once
    # the cross layout makes exactly five edges continuous in the atlas
    adjacent = {frozenset((s.a.patch, s.b.patch)) for s in seams if s.adjacent}
    assert adjacent == {frozenset(x) for x in [(0, 2), (1, 2), (2, 3), (3, 4), (2, 5)]}
    # the 12 edges are the 12 distinct edges of the cube
    edges = {frozenset(map(tuple, np.round(s.edge, 6))) for s in seams}
    assert len(edges) == 12


def _texel_centers_3d(l):
    """(6, l, l, 3) box-surface point of each patch texel's center."""
    k = (np.arange(l) + 0.5) / l
    s, t = np.meshgrid(k, k)
    return np.stack([patch_point(p, s, t) for p in range(6)])


def test_seam_texels_image_the_same_edge_points():
    l = 64
    pos = _texel_centers_3d(l)
    a, b = seam_borders(pos)
    assert a.shape == (12, l, 3)
    # matched border texels are half a texel from the edge on either side: <= 1 texel apart
    assert np.linalg.norm(a - b, axis=-1).max() <= 1.0 / l + 1e-9
    # a texture that is a smooth function of 3-D position is nearly seamless; noise is not
    smooth = np.concatenate([pos, np.ones(pos.shape[:-1] + (1,))], -1)
    noise = np.random.default_rng(0).random(smooth.shape)
    assert seam_consistency(smooth) < 0.5 / l
    assert seam_consistency(noise) > 0.2


def test_seam_indices_work_on_flat_arrays():
    l = 16
    idx_a, idx_b = seam_texel_indices(l)
    assert idx_a.shape == idx_b.shape == (12, l)
    assert idx_a.max() < 6 * l * l and idx_b.min() >= 0
    pos = _texel_centers_3d(l)
    flat = pos.reshape(6 * l * l, 3)
    np.testing.assert_array_equal(flat[idx_a], seam_borders(pos)[0])
