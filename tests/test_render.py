"""The ray-traced renderer: real embree renders of small analytic scenes, checked
against colors, lighting and projections computed independently here."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import trimesh

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import (
    Camera,
    contact_sheet,
    lighting,
    render,
    render_views,
    unit_cube_normalization,
    view_cameras,
)
from tmnet_jax.geometry.textured import Material, TexturedMesh

IDENTITY = (np.zeros(3), 1.0)
SIZE = 64
FOV = 35.0
EYE_Z = 2.0
FRONT = Camera((0.0, 0.0, EYE_Z), (0.0, 0.0, 0.0), fov_deg=FOV)


def _quad(z: float, half: float = 0.5, image=None, color=(1.0, 1.0, 1.0, 1.0)) -> TexturedMesh:
    """A square [-half, half]^2 in the plane z, facing +z, with glTF UVs (u right, v up)."""
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    material = Material("quad", np.asarray(color, float), image)
    return TexturedMesh(v, faces, (material,), np.zeros(2, np.int64), uv=uv)


def _pixel_world_xy(z: float, size: int = SIZE) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) (size, size) where each pixel centre's ray from FRONT meets the plane z."""
    half = math.tan(math.radians(FOV) / 2)
    centres = ((np.arange(size) + 0.5) / size * 2 - 1) * half * (EYE_Z - z)
    return np.meshgrid(centres, -centres)  # row 0 at the top: y decreases down the rows


def _expected(rgb, factor) -> np.ndarray:
    return np.rint(np.clip(np.asarray(rgb, float) * factor, 0, 1) * 255)


def _front_factor(camera: Camera = FRONT) -> float:
    """Lighting of a surface that faces the camera squarely."""
    return float(lighting(camera.basis()[2][None], camera)[0])


def test_textured_quad_quadrants_and_back_side():
    quadrant_rgb = {"tl": (230, 30, 30), "tr": (30, 200, 40), "bl": (40, 60, 220), "br": (240, 220, 20)}
    image = np.zeros((64, 64, 4), np.uint8)
    image[..., 3] = 255
    image[:32, :32, :3] = quadrant_rgb["tl"]  # texel row 0 is v = 1: the top of the quad
    image[:32, 32:, :3] = quadrant_rgb["tr"]
    image[32:, :32, :3] = quadrant_rgb["bl"]
    image[32:, 32:, :3] = quadrant_rgb["br"]
    quad = _quad(0.0, image=image)
    x, y = _pixel_world_xy(0.0)
    factor = _front_factor()
    for camera, mirror in ((FRONT, 1.0), (Camera((0, 0, -EYE_Z), (0, 0, 0), fov_deg=FOV), -1.0)):
        img = render([quad], camera, SIZE, normalization=IDENTITY)
        assert img.shape == (SIZE, SIZE, 3) and img.dtype == np.uint8
        wx = mirror * x  # seen from behind, image left is world +x
        inside = {
            "tl": (wx < -0.08) & (wx > -0.42) & (y > 0.08) & (y < 0.42),
            "tr": (wx > 0.08) & (wx < 0.42) & (y > 0.08) & (y < 0.42),
            "bl": (wx < -0.08) & (wx > -0.42) & (y < -0.08) & (y > -0.42),
            "br": (wx > 0.08) & (wx < 0.42) & (y < -0.08) & (y > -0.42),
        }
        for name, mask in inside.items():
            assert mask.sum() > 50
            want = _expected(np.array(quadrant_rgb[name]) / 255, factor)
            assert np.abs(img[mask].astype(int) - want).max() <= 1, name
        outside = (np.abs(x) > 0.55) | (np.abs(y) > 0.55)
        assert (img[outside] == 255).all()


def test_alpha_hole_shows_surface_behind_and_transparent_quad_shows_background():
    image = np.full((32, 32, 4), 255, np.uint8)
    image[..., :3] = (200, 40, 40)
    image[:, :16, 3] = 0  # left half of the front quad is a hole
    front = _quad(0.1, image=image)
    back = _quad(-0.1, half=0.7, color=(0.1, 0.3, 0.9, 1.0))
    img = render([front, back], FRONT, SIZE, normalization=IDENTITY)
    factor = _front_factor()
    x, y = _pixel_world_xy(0.1)
    rows_ok = np.abs(y) < 0.4
    hole = rows_ok & (x < -0.08) & (x > -0.4)
    solid = rows_ok & (x > 0.08) & (x < 0.4)
    assert np.abs(img[hole].astype(int) - _expected((0.1, 0.3, 0.9), factor)).max() <= 1
    assert np.abs(img[solid].astype(int) - _expected((200 / 255, 40 / 255, 40 / 255), factor)).max() <= 1

    clear = _quad(0.0, color=(0.9, 0.1, 0.1, 0.0))
    assert (render([clear], FRONT, SIZE, normalization=IDENTITY) == 255).all()


def test_max_layers_bounds_the_surfaces_a_ray_examines():
    layers = [_quad(0.3 - 0.1 * k, color=(1.0, 0.0, 0.0, 0.2)) for k in range(3)]
    back = _quad(-0.2, color=(0.0, 0.5, 0.0, 1.0))
    centre = SIZE // 2
    seen = render(layers + [back], FRONT, SIZE, normalization=IDENTITY, max_layers=4)
    assert np.abs(seen[centre, centre].astype(int) - _expected((0, 0.5, 0), _front_factor())).max() <= 1
    cut = render(layers + [back], FRONT, SIZE, normalization=IDENTITY, max_layers=3)
    assert (cut[centre, centre] == 255).all()


def _sphere_hits(camera: Camera, size: int, radius: float):
    """Analytic ray / sphere (centre 0) hits: per pixel (size*size,) hit mask, unit normals, cos to viewer."""
    origins, dirs = camera.rays(size, size)
    b = np.einsum("mc,mc->m", origins, dirs)
    disc = b**2 - (np.einsum("mc,mc->m", origins, origins) - radius**2)
    hit = disc > 0
    t = -b - np.sqrt(np.where(hit, disc, 0))
    normals = (origins + t[:, None] * dirs) / radius
    facing = -np.einsum("mc,mc->m", normals, dirs)
    return hit, normals, facing, disc


def test_sphere_lighting_matches_analytic_normals():
    sphere = trimesh.creation.icosphere(subdivisions=4)
    color = np.array([0.8, 0.6, 0.4, 1.0])
    mesh = TexturedMesh(sphere.vertices, sphere.faces, (Material("m", color),), np.zeros(len(sphere.faces), np.int64))
    camera = view_cameras(12)[1]
    img = render([mesh], camera, SIZE, normalization=(np.zeros(3), 0.5)).reshape(-1, 3).astype(int)
    hit, normals, facing, disc = _sphere_hits(camera, SIZE, 0.5)

    interior = hit & (facing > 0.3)
    assert interior.sum() > 300
    want = _expected(color[:3], lighting(normals[interior], camera)[:, None])
    error = np.abs(img[interior] - want)
    # The facets deviate from the sphere by up to ~2.5 degrees.
    assert error.max() <= 9 and error.mean() < 2.5

    miss = disc < -0.01
    assert (img[miss] == 255).all()

    # The brightest rendered pixel looks at the point the lighting peaks at.
    probe = trimesh.creation.icosphere(subdivisions=5).vertices
    peak = probe[np.argmax(lighting(probe, camera))]
    on = np.flatnonzero(hit & (facing > 0.1))
    brightest = on[np.argmax(img[on].sum(1))]
    assert np.degrees(np.arccos(np.clip(normals[brightest] @ peak, -1, 1))) < 10


def test_lighting_is_camera_relative_and_clamped():
    cams = view_cameras(12)
    factors = [float(lighting(c.basis()[2][None], c)[0]) for c in cams]
    assert np.allclose(factors, factors[0])
    n = trimesh.creation.icosphere(subdivisions=3).vertices
    f = lighting(n, cams[0])
    assert f.min() >= 0 and f.max() <= 1 and f.max() > f.min()


def test_view_cameras_spacing_and_aim():
    for count in (12, 6):
        cams = view_cameras(count)
        assert len(cams) == count
        eyes = np.array([c.eye for c in cams])
        azimuth = np.degrees(np.arctan2(eyes[:, 0], eyes[:, 2]))
        steps = np.diff(np.unwrap(np.radians(azimuth)))
        assert np.allclose(np.degrees(steps), 360 / count)
        assert abs(eyes[0, 0]) < 1e-12 and eyes[0, 2] > 0 and (eyes[:, 1] > 0).all()
        elevation = np.degrees(np.arcsin(eyes[:, 1] / np.linalg.norm(eyes, axis=1)))
        assert np.allclose(elevation, 20.0)
        for c in cams:
            _, d = c.rays(1, 1)  # the single pixel's ray is the optical axis
            assert np.allclose(d[0], -c.eye / np.linalg.norm(c.eye))


def test_unit_cube_normalised_shapes_fit_every_view():
    cube = TexturedMesh.plain(_trimesh_mesh(trimesh.creation.box(extents=(3.0, 3.0, 3.0))))
    bar = TexturedMesh.plain(_trimesh_mesh(trimesh.creation.box(extents=(4.0, 0.5, 0.5))))
    for meshes in ([cube], [bar]):
        cover, span = [], []
        for img in render_views(meshes, views=12, size=48):
            shape = (img != 255).any(-1)
            border = np.concatenate([shape[0], shape[-1], shape[:, 0], shape[:, -1]])
            assert not border.any()
            cols = np.flatnonzero(shape.any(0))
            cover.append(shape.mean())
            span.append((cols[-1] - cols[0] + 1) / 48)
        # The cube's corners reach furthest out; the bar (seen end-on in two views) spans half the frame.
        assert (min(cover) > 0.2) if meshes[0] is cube else (min(cover) > 0.01 and max(span) > 0.5)
    cube_cover = [(img != 255).any(-1).mean() for img in render_views([cube], views=6, size=48)]
    assert min(cube_cover) > 0.2


def _trimesh_mesh(t: trimesh.Trimesh) -> Mesh:
    return Mesh(np.asarray(t.vertices, float), np.asarray(t.faces, np.int64))


def test_unit_cube_normalization():
    v = np.array([[1.0, 2.0, 3.0], [3.0, 3.0, 3.5], [2.0, 2.5, 4.0]])
    center, scale = unit_cube_normalization(v)
    out = (v - center) * scale
    assert np.allclose(out.max(0) + out.min(0), 0)
    assert np.isclose((out.max(0) - out.min(0)).max(), 1.0)
    with pytest.raises(ShapeError):
        unit_cube_normalization(np.ones((4, 3)))
    with pytest.raises(ShapeError):
        unit_cube_normalization(np.ones((4, 2)))


def test_render_views_contact_sheet_and_png(tmp_path):
    left = _quad(0.0, color=(0.9, 0.2, 0.2, 1.0))
    right = TexturedMesh(
        left.vertices + [1.2, 0.3, -0.4],
        left.faces,
        (Material("b", np.array([0.2, 0.2, 0.9, 1.0])),),
        left.face_material,
    )
    images = render_views([left, right], views=6, size=(40, 56))
    assert len(images) == 6
    assert all(im.shape == (40, 56, 3) and im.dtype == np.uint8 for im in images)
    assert not np.array_equal(images[0], images[1])
    norm = unit_cube_normalization(np.concatenate([left.vertices, right.vertices]))
    assert np.array_equal(images[2], render([left, right], view_cameras(6)[2], (40, 56), normalization=norm))

    sheet = contact_sheet(images, columns=4, padding=4)
    assert sheet.shape == (2 * 40 + 4, 4 * 56 + 3 * 4, 3) and sheet.dtype == np.uint8
    assert np.array_equal(sheet[44:84, 60:116], images[5])
    assert (sheet[40:44] == 255).all() and (sheet[44:, 120:] == 255).all()
    assert contact_sheet(images).shape == (2 * 40 + 4, 3 * 56 + 2 * 4, 3)

    path = tmp_path / "views" / "sheet.png"
    save_png(path, sheet)
    back = cv2.cvtColor(cv2.imread(str(path), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
    assert np.array_equal(back, sheet)
    assert sorted(p.name for p in path.parent.iterdir()) == ["sheet.png"]


def test_vertex_and_material_colors():
    corners = np.array([[1.0, 0, 0, 1], [0, 1.0, 0, 1], [0, 0, 1.0, 1]])
    tri_v = np.array([[-0.5, -0.5, 0.0], [0.0, -0.5, 0.0], [-0.25, 0.4, 0.0]])
    colored = TexturedMesh(
        tri_v, np.array([[0, 1, 2]]), (Material("vc"),), np.zeros(1, np.int64), vertex_colors=corners
    )
    plain = TexturedMesh(
        tri_v + [0.6, 0, 0],
        np.array([[0, 1, 2]]),
        (Material("mc", np.array([0.2, 0.7, 0.3, 1.0])),),
        np.zeros(1, np.int64),
    )
    img = render([colored, plain], FRONT, SIZE, normalization=IDENTITY).reshape(-1, 3).astype(int)
    factor = _front_factor()
    x, y = (a.ravel() for a in _pixel_world_xy(0.0))
    points = np.stack([x, y, np.zeros_like(x)], 1)

    for tri, check in ((tri_v, "vertex"), (tri_v + [0.6, 0, 0], "material")):
        bary = trimesh.triangles.points_to_barycentric(np.repeat(tri[None], len(points), 0), points)
        inside = (bary > 0.06).all(1)
        assert inside.sum() > 30
        if check == "vertex":
            want = _expected(bary[inside] @ corners[:, :3], factor)
            # Each corner's neighbourhood is dominated by that corner's color.
            for k in range(3):
                near = inside & (bary[:, k] > 0.7)
                assert near.any() and (img[near].argmax(1) == k).all()
        else:
            want = _expected((0.2, 0.7, 0.3), factor)
        assert np.abs(img[inside] - want).max() <= 1, check


def test_bad_arguments_raise_shape_error():
    quad = _quad(0.0)
    with pytest.raises(ShapeError):
        render([quad], FRONT, 0)
    with pytest.raises(ShapeError):
        render([quad], FRONT, (8, 8, 8))
    with pytest.raises(ShapeError):
        render([quad], FRONT, 8, max_layers=0)
    with pytest.raises(ShapeError):
        render([], FRONT, 8)
    with pytest.raises(ShapeError):
        render([quad], FRONT, 8, normalization=(np.zeros(3), 0.0))
    with pytest.raises(ShapeError):
        Camera((0, 0, 1), (0, 0, 1))
    with pytest.raises(ShapeError):
        Camera((0, 1, 0), (0, 0, 0))  # looking straight down with up = y
    with pytest.raises(ShapeError):
        view_cameras(0)
    with pytest.raises(ShapeError):
        contact_sheet([np.zeros((4, 4, 3), np.uint8), np.zeros((5, 4, 3), np.uint8)])
    with pytest.raises(ShapeError):
        save_png("unused.png", np.zeros((4, 4), np.uint8))
