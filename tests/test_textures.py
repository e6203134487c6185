"""Textured mesh input, baking with alpha, export round trips."""

import warnings

import cv2
import numpy as np
import pytest
import trimesh

from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.baking import BakeConfig, bake_atlas, bake_patches, texel_points
from tmnet_jax.geometry.box import atlas_to_patches, patch_point, template_box
from tmnet_jax.geometry.export import box_part_mesh, export_glb, export_obj
from tmnet_jax.geometry.registration import register_to_mesh
from tmnet_jax.geometry.textured import Material, TexturedMesh, sample_bilinear
from tmnet_jax.geometry.textured_io import TextureWarning, load_textured

QUAD_OBJ = """mtllib quad.mtl
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
usemtl {material}
f 1/1 2/2 3/3
f 1/1 3/3 4/4
"""
QUAD_MTL = """newmtl tex
Kd 0.2 0.4 0.6
map_Kd {image}

newmtl plain
Kd 0.2 0.4 0.6
"""


def _quadrant_image(size=8):
    """RGBA image: top-left red, top-right green, bottom-left blue, bottom-right white (rows from the top)."""
    img = np.zeros((size, size, 4), np.uint8)
    h = size // 2
    img[:h, :h] = (255, 0, 0, 255)
    img[:h, h:] = (0, 255, 0, 255)
    img[h:, :h] = (0, 0, 255, 255)
    img[h:, h:] = (255, 255, 255, 255)
    return img


def _write_quad(tmp_path, material="tex", image="quad.png", write_image=True, alpha_hole=False):
    (tmp_path / "quad.obj").write_text(QUAD_OBJ.format(material=material))
    (tmp_path / "quad.mtl").write_text(QUAD_MTL.format(image=image))
    if write_image:
        img = _quadrant_image()
        if alpha_hole:
            img[:4, :4, 3] = 0
        cv2.imwrite(str(tmp_path / image), cv2.cvtColor(img, cv2.COLOR_RGBA2BGRA))
    return tmp_path / "quad.obj"


def test_obj_image_texture_lookup(tmp_path):
    [(name, mesh)] = load_textured(_write_quad(tmp_path))
    assert mesh.uv is not None and mesh.materials[0].image is not None
    # uv (0.25, 0.75) is the top-left quadrant of the image: red
    face = np.array([1])  # triangle 1-3-4 covers the upper-left half of the quad
    point = np.array([[0.25, 0.75, 0.0]])
    bary = trimesh.triangles.points_to_barycentric(mesh.vertices[mesh.faces[face]], point)
    np.testing.assert_allclose(mesh.color_at(face, bary)[0], [1, 0, 0, 1], atol=1e-6)


def test_material_color_only(tmp_path):
    [(_, mesh)] = load_textured(_write_quad(tmp_path, material="plain"))
    np.testing.assert_allclose(mesh.color_at(np.array([0]), np.full((1, 3), 1 / 3))[0], [0.2, 0.4, 0.6, 1.0], atol=1e-6)


def test_missing_texture_warns_and_uses_material_color(tmp_path):
    path = _write_quad(tmp_path, image="gone.png", write_image=False)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        [(_, mesh)] = load_textured(path)
    messages = [str(w.message) for w in caught if issubclass(w.category, TextureWarning)]
    assert len(messages) == 1 and "gone.png" in messages[0] and "quad.mtl" in messages[0]
    np.testing.assert_allclose(mesh.color_at(np.array([0]), np.full((1, 3), 1 / 3))[0], [0.2, 0.4, 0.6, 1.0], atol=1e-6)


def test_vertex_colors_and_glb(tmp_path):
    sphere = trimesh.creation.icosphere(2)
    sphere.visual.vertex_colors = np.tile([[255, 0, 0, 255]], (len(sphere.vertices), 1))
    sphere.export(tmp_path / "red.ply")
    [(_, mesh)] = load_textured(tmp_path / "red.ply")
    assert mesh.vertex_colors is not None
    np.testing.assert_allclose(mesh.color_at(np.array([3]), np.full((1, 3), 1 / 3))[0], [1, 0, 0, 1], atol=1e-6)
    [(_, quad)] = load_textured(_write_quad(tmp_path))
    export_glb({"quad": quad}, tmp_path / "quad.glb")
    [(_, back)] = load_textured(tmp_path / "quad.glb")
    assert back.materials[0].image is not None and back.uv is not None


def test_unreadable_mesh_names_the_file(tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF this is not a valid file")
    with pytest.raises(InvalidMeshError, match="broken.glb"):
        load_textured(bad)
    with pytest.raises(InvalidMeshError, match="does not exist"):
        load_textured(tmp_path / "none.obj")


def test_bilinear_sampling_wraps_and_interpolates():
    img = np.zeros((2, 2, 4), np.uint8)
    img[..., 3] = 255
    img[0, 0, 0] = 255  # top-left texel red
    # the center of the top-left texel is uv (0.25, 0.75)
    np.testing.assert_allclose(sample_bilinear(img, np.array([[0.25, 0.75]]))[0], [1, 0, 0, 1])
    np.testing.assert_allclose(sample_bilinear(img, np.array([[0.5, 0.75]]))[0, 0], 0.5)  # half way to the right texel
    np.testing.assert_allclose(sample_bilinear(img, np.array([[1.25, -0.25]]))[0], [1, 0, 0, 1])  # wraps


def _position_colored_box(extents):
    """A finely subdivided box whose vertex color encodes its position (a smooth, known texture)."""
    m = trimesh.creation.box(extents=extents)
    for _ in range(4):
        m = m.subdivide()
    v = m.vertices
    colors = np.concatenate([(v - v.min(0)) / (v.max(0) - v.min(0)), np.ones((len(v), 1))], 1)
    return TexturedMesh(
        v, m.faces, (Material("pos"),), np.zeros(len(m.faces), np.int64), vertex_colors=colors, source="box"
    )


def test_bake_reproduces_a_known_texture(chair_box):
    part = _position_colored_box((0.4, 0.6, 0.3))
    v = register_to_mesh(part.mesh, chair_box).vertices
    config = BakeConfig(l=32)
    patches = bake_patches(v, chair_box, part, config=config)
    assert patches.shape == (6, 32, 32, 4) and patches.dtype == np.uint8
    assert (patches[..., 3] == 255).all()  # a solid box has no holes
    points = texel_points(v, chair_box, 32)
    lo, hi = part.vertices.min(0), part.vertices.max(0)
    expected = (points - lo) / (hi - lo)
    assert np.abs(patches[..., :3] / 255.0 - expected).mean() < 0.01


def test_bake_holes_get_alpha_zero(chair_box):
    # a slab with a square hole through it (four bars around the hole)
    bars = [
        P.box((1.0, 0.3, 0.1), center=(0, 0.35, 0)),
        P.box((1.0, 0.3, 0.1), center=(0, -0.35, 0)),
        P.box((0.3, 0.4, 0.1), center=(-0.35, 0, 0)),
        P.box((0.3, 0.4, 0.1), center=(0.35, 0, 0)),
    ]
    frame = P.combine(bars, "frame")
    part = TexturedMesh.plain(frame, (0.9, 0.1, 0.1, 1))
    v = register_to_mesh(frame, chair_box).vertices
    atlas = bake_atlas(v, chair_box, part, config=BakeConfig(l=64))
    front = atlas_to_patches(atlas)[2]  # the +z face
    assert front[32, 32, 3] == 0  # the middle of the front face lies over the hole
    assert front[4, 32, 3] == 255  # near the top edge lies the frame
    assert np.all(front[front[..., 3] == 255][:, :3] == [230, 26, 26])
    # alpha-0 texels are filled with the nearest opaque color (no black fringes)
    assert np.all(front[32, 32, :3] == [230, 26, 26])


def test_bake_respects_source_alpha(chair_box):
    part = _position_colored_box((0.4, 0.4, 0.4))
    colors = part.vertex_colors.copy()
    colors[part.vertices[:, 1] > 0.0, 3] = 0.0  # upper half fully transparent in the source
    part = TexturedMesh(part.vertices, part.faces, part.materials, part.face_material, vertex_colors=colors)
    v = register_to_mesh(part.mesh, chair_box).vertices
    patches = bake_patches(v, chair_box, part, config=BakeConfig(l=32))
    assert (patches[0, ..., 3] == 0).all()  # the top face is transparent
    assert (patches[5, ..., 3] == 255).all()  # the bottom face is not


def test_export_round_trips_in_trimesh(tmp_path, chair_box):
    box = template_box("chair", l=32)
    atlas = np.zeros((96, 128, 4), np.uint8)
    atlas[..., 0] = np.arange(128)[None] * 2
    atlas[..., 1] = np.arange(96)[:, None] * 2
    atlas[..., 3] = 255
    atlas[40:50, 40:50, 3] = 0
    parts = {
        "back": box_part_mesh(box.vertices, atlas, box, "back"),
        "seat": box_part_mesh(box.vertices + [2, 0, 0], atlas, box, "seat"),
    }
    export_glb(parts, tmp_path / "s.glb")
    obj = export_obj(parts, tmp_path, "s")
    assert (tmp_path / "s_back.png").exists() and "map_d s_back.png" in (tmp_path / "s.mtl").read_text()
    for path in (tmp_path / "s.glb", obj):
        loaded = dict(load_textured(path))
        assert set(loaded) == {"back", "seat"}, path
        for name, mesh in loaded.items():
            image = mesh.materials[0].image
            assert image.shape == (96, 128, 4) and image[45, 45, 3] == 0
            ref = parts[name]
            probe = np.arange(0, len(ref.faces), 97)
            bary = np.full((len(probe), 3), 1 / 3)
            # same colors at the same face centers (the face order is kept)
            np.testing.assert_allclose(mesh.color_at(probe, bary), ref.color_at(probe, bary), atol=2e-3)
    scene = trimesh.load(tmp_path / "s.glb")
    materials = [g.visual.material for g in scene.geometry.values()]
    assert all(m.alphaMode == "MASK" for m in materials)


def test_box_uv_split_matches_per_corner_uvs():
    box = template_box("chair", l=64)
    vertex_index, uv, faces = box.uv_split()
    np.testing.assert_allclose(uv[faces], box.uv_normalized())
    np.testing.assert_array_equal(vertex_index[faces], box.faces)
    for p in range(6):
        grid = box.patch_vertex_grid(p)
        nt, ns = grid.shape
        s, t = np.meshgrid(np.linspace(0, 1, ns), np.linspace(0, 1, nt))
        np.testing.assert_allclose(box.vertices[grid], patch_point(p, s, t))


def test_rgb_atlas_exports_opaque_without_alpha(tmp_path):
    """A car's RGB atlas: an RGB PNG with no map_d in the OBJ's materials, GLB alphaMode OPAQUE, same colours."""
    box = template_box("car", l=16)
    atlas = np.zeros((48, 64, 3), np.uint8)
    atlas[..., 0] = np.arange(64)[None] * 4
    atlas[..., 1] = np.arange(48)[:, None] * 5
    atlas[..., 2] = 90
    parts = {"body": box_part_mesh(box.vertices, atlas, box, "body")}
    export_glb(parts, tmp_path / "s.glb")
    obj = export_obj(parts, tmp_path, "s")
    png = cv2.imread(str(tmp_path / "s_body.png"), cv2.IMREAD_UNCHANGED)
    assert png.shape == (48, 64, 3)
    assert "map_Kd s_body.png" in (tmp_path / "s.mtl").read_text() and "map_d" not in (tmp_path / "s.mtl").read_text()
    scene = trimesh.load(tmp_path / "s.glb")
    assert [g.visual.material.alphaMode for g in scene.geometry.values()] == ["OPAQUE"]
    for path in (tmp_path / "s.glb", obj):
        (mesh,) = dict(load_textured(path)).values()
        probe = np.arange(0, len(mesh.faces), 53)
        bary = np.full((len(probe), 3), 1 / 3)
        colours = mesh.color_at(probe, bary)
        np.testing.assert_allclose(colours, parts["body"].color_at(probe, bary), atol=2e-3)
        assert np.all(colours[:, 3] == 1.0)
