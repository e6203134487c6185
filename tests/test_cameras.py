"""Cameras: orbit parameters against view_cameras, camera files (round trip and every kind of bad file),
foreground masks, and the camera estimate on real ray-traced renders of an asymmetric chair seen from
known cameras."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.cameras import (
    camera_record,
    estimate_camera,
    fit_size,
    foreground_mask,
    orbit_camera,
    orbit_parameters,
    random_cameras,
    read_camera,
    resize_mask,
    silhouette_iou,
    view_angle_error,
    write_camera,
)
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.render import Camera, Scene, view_cameras
from tmnet_jax.geometry.textured import TexturedMesh


def _same_camera(a: Camera, b: Camera, atol: float = 1e-12) -> bool:
    return (
        np.allclose(a.eye, b.eye, rtol=0, atol=atol)
        and np.allclose(a.target, b.target, rtol=0, atol=atol)
        and np.allclose(a.up, b.up, rtol=0, atol=atol)
        and a.fov_deg == b.fov_deg
    )


# ------------------------------------------------------------------------------------------------ orbits


def test_orbit_camera_matches_view_cameras():
    for k, camera in enumerate(view_cameras(12)):
        assert _same_camera(orbit_camera(360 * k / 12, 20, 3), camera, atol=0)
    for k, camera in enumerate(view_cameras(7, elevation_deg=-15, distance=2.2, fov_deg=50)):
        assert _same_camera(orbit_camera(360 * k / 7, -15, 2.2, fov_deg=50), camera)
    # Azimuth 90 sees the +x side; the target moves the whole camera.
    assert np.allclose(orbit_camera(90, 0, 2).eye, (2, 0, 0))
    shifted = orbit_camera(90, 0, 2, target=(0.1, 0.2, 0.3))
    assert np.allclose(shifted.eye, (2.1, 0.2, 0.3)) and np.allclose(shifted.target, (0.1, 0.2, 0.3))
    with pytest.raises(ShapeError, match="distance"):
        orbit_camera(0, 0, 0)
    with pytest.raises(ShapeError, match="elevation"):
        orbit_camera(0, 90, 3)


@pytest.mark.parametrize(
    "azimuth, elevation, distance, target",
    [(0, 0, 3, (0, 0, 0)), (40, 25, 3.1, (0, 0, 0)), (230, -10, 2.8, (0.05, -0.04, 0.02)), (359.5, 80, 1.5, (1, 2, 3))],
)
def test_orbit_parameters_invert_orbit_camera(azimuth, elevation, distance, target):
    got = orbit_parameters(orbit_camera(azimuth, elevation, distance, target=target))
    assert np.allclose(got, (azimuth, elevation, distance), atol=1e-9)
    assert 0 <= got[0] < 360
    # Negative azimuths come back in [0, 360).
    assert math.isclose(orbit_parameters(orbit_camera(-30, 5, 2))[0], 330, abs_tol=1e-9)


def test_random_cameras_are_reproducible_and_in_range():
    cameras = random_cameras(np.random.default_rng(3), 200, elevation_deg=10, elevation_jitter_deg=5, distance=2)
    again = random_cameras(np.random.default_rng(3), 200, elevation_deg=10, elevation_jitter_deg=5, distance=2)
    assert len(cameras) == 200 and all(_same_camera(a, b, atol=0) for a, b in zip(cameras, again))
    params = np.array([orbit_parameters(c) for c in cameras])
    assert (params[:, 0] >= 0).all() and (params[:, 0] < 360).all() and np.ptp(params[:, 0]) > 300
    assert (params[:, 1] >= 5 - 1e-9).all() and (params[:, 1] <= 15 + 1e-9).all()
    assert (params[:, 2] >= 1.6 - 1e-9).all() and (params[:, 2] <= 2.4 + 1e-9).all()
    assert all(np.allclose(c.target, 0) and c.fov_deg == 35 for c in cameras)
    with pytest.raises(ShapeError):
        random_cameras(np.random.default_rng(0), 1, elevation_deg=85, elevation_jitter_deg=10)


def test_view_angle_error():
    assert math.isclose(view_angle_error(orbit_camera(0, 0, 3), orbit_camera(90, 0, 3)), 90, abs_tol=1e-9)
    assert math.isclose(view_angle_error(orbit_camera(10, 0, 3), orbit_camera(190, 0, 3)), 180, abs_tol=1e-6)
    # Distance and a moved target (the whole camera translated) do not change the viewing direction.
    assert view_angle_error(orbit_camera(40, 25, 3), orbit_camera(40, 25, 5, target=(0.2, 0, 0))) < 1e-6
    assert math.isclose(view_angle_error(orbit_camera(0, 0, 3), orbit_camera(0, 30, 2)), 30, abs_tol=1e-9)


# ---------------------------------------------------------------------------------------------- camera files


def test_camera_file_round_trip(tmp_path):
    camera = Camera((0.3, 1.2, 2.9), (0.05, -0.02, 0.0), (0.0, 1.0, 0.1), 42.5)
    path = tmp_path / "views" / "photo.camera.json"
    write_camera(path, camera, (120, 160), silhouette_iou=0.97, source="photo.png")
    record = json.loads(path.read_text())
    assert record == {**camera_record(camera, (120, 160)), "silhouette_iou": 0.97, "source": "photo.png"}
    assert record["look_at"] == [0.05, -0.02, 0.0] and record["image_size"] == [120, 160]
    assert all(type(v) is float for key in ("eye", "look_at", "up") for v in record[key])
    loaded, size = read_camera(path)
    assert size == (120, 160) and _same_camera(loaded, camera, atol=0)
    write_camera(path, orbit_camera(40, 25, 3.1), 64)  # a square size; overwrites
    loaded, size = read_camera(path)
    assert size == (64, 64) and _same_camera(loaded, orbit_camera(40, 25, 3.1))
    with pytest.raises(ShapeError, match="fov_deg"):
        write_camera(path, camera, 64, fov_deg=10)


GOOD = {"eye": [0.0, 0.5, 3.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_deg": 35.0}
GOOD["image_size"] = [96, 128]


_DROP = object()


def _bad(**changes) -> str:
    """GOOD as JSON text with keys changed (or dropped: _DROP)."""
    record = {**GOOD, **changes}
    return json.dumps({k: v for k, v in record.items() if v is not _DROP})


@pytest.mark.parametrize(
    "text, words",
    [
        ("{not json", ["not valid JSON"]),
        ("", ["not valid JSON"]),
        ("[1, 2, 3]", ["JSON object", "list"]),
        ("{}", ["eye", "look_at", "up", "fov_deg", "image_size"]),
        (_bad(up=_DROP, image_size=_DROP), ["lacks", "up, image_size"]),
        (_bad(eye="front"), ["eye", "three numbers"]),
        (_bad(eye=[0, 1]), ["eye"]),
        (_bad(look_at=[0, True, 0]), ["look_at"]),
        (_bad(up={"x": 0}), ["up"]),
        ('{"eye": [0, 0, NaN], "look_at": [0, 0, 0], "up": [0, 1, 0], "fov_deg": 35, "image_size": [8, 8]}', ["eye"]),
        (_bad(look_at=[1e400, 0, 0]).replace("Infinity", "1e400"), ["look_at", "finite"]),
        (_bad(eye=[7, 0, 0]).replace("[7,", "[1" + "0" * 400 + ","), ["eye", "finite"]),
        (_bad(fov_deg="35"), ["fov_deg"]),
        (_bad(fov_deg=0), ["fov_deg"]),
        (_bad(fov_deg=180), ["fov_deg"]),
        (_bad(image_size=[0, 64]), ["image_size"]),
        (_bad(image_size=[64.5, 64]), ["image_size"]),
        (_bad(image_size=[64]), ["image_size"]),
        (_bad(image_size="64x64"), ["image_size"]),
        (_bad(image_size=[-8, 8]), ["image_size"]),
        (_bad(look_at=[0.0, 0.5, 3.0]), ["eye and look_at"]),
        (_bad(up=[0.0, -1.0, -6.0]), ["up", "parallel"]),
        (_bad(up=[0, 0, 0]), ["up"]),
    ],
)
def test_bad_camera_file_names_file_and_problem(tmp_path, text, words):
    path = tmp_path / "bad.camera.json"
    path.write_text(text)
    with pytest.raises(ShapeError) as info:
        read_camera(path)
    message = str(info.value)
    assert str(path) in message and "\n" not in message
    for word in words:
        assert word in message, (word, message)


def test_unreadable_camera_files(tmp_path):
    for path, words in ((tmp_path / "absent.json", "no such camera file"), (tmp_path, "cannot read")):
        with pytest.raises(ShapeError) as info:
            read_camera(path)
        assert str(path) in str(info.value) and words in str(info.value)
    integral = tmp_path / "integral.json"
    integral.write_text(_bad(image_size=[96.0, 128]))  # integral floats are integers
    assert read_camera(integral)[1] == (96, 128)


# ------------------------------------------------------------------------------------------------------ masks


def test_foreground_mask_from_alpha():
    image = np.zeros((20, 30, 4), np.uint8)
    image[..., :3] = 255  # a white, fully transparent background: colour must not matter
    image[5:15, 8:20, 3] = 200
    image[5:15, 8:10, 3] = 100  # below half: background
    image[5:15, 8:20, :3] = 255
    mask = foreground_mask(image)
    expected = np.zeros((20, 30), bool)
    expected[5:15, 10:20] = True
    assert mask.dtype == bool and np.array_equal(mask, expected)


def test_foreground_mask_from_border_colour():
    image = np.full((40, 50, 3), 255, np.uint8)
    image[0, :10] = (0, 0, 0)  # a few dark border pixels do not move the median
    image[10:30, 15:35] = (250, 250, 240)  # differs by 15 in blue only
    image[12:14, 17:19] = (246, 250, 255)  # differs by 9: background at the default threshold
    expected = np.zeros((40, 50), bool)
    expected[10:30, 15:35] = True
    expected[12:14, 17:19] = False
    expected[0, :10] = True
    assert np.array_equal(foreground_mask(image), expected)
    assert foreground_mask(image, threshold=20)[10:30, 15:35].sum() == 0
    # Fully opaque RGBA is cut out by colour, as RGB; a dark background works the same way.
    opaque = np.concatenate([255 - image, np.full((40, 50, 1), 255, np.uint8)], axis=-1)
    assert np.array_equal(foreground_mask(opaque), expected)


def test_foreground_mask_errors():
    with pytest.raises(ShapeError, match="no foreground"):
        foreground_mask(np.full((16, 16, 3), 255, np.uint8))
    transparent = np.zeros((16, 16, 4), np.uint8)
    transparent[..., 3] = 127
    with pytest.raises(ShapeError, match="no foreground"):
        foreground_mask(transparent)
    for bad in (np.zeros((16, 16), np.uint8), np.zeros((16, 16, 3), np.float32), np.zeros((16, 16, 2), np.uint8)):
        with pytest.raises(ShapeError, match="uint8"):
            foreground_mask(bad)


def test_silhouette_iou_and_resize():
    a = np.zeros((10, 10), bool)
    b = np.zeros((10, 10), bool)
    assert silhouette_iou(a, b) == 0.0
    a[:5] = True
    b[:, :5] = True
    assert math.isclose(silhouette_iou(a, b), 25 / 75)
    assert silhouette_iou(a, a) == 1.0
    with pytest.raises(ShapeError):
        silhouette_iou(a, np.zeros((10, 11), bool))
    assert fit_size((120, 160), 48) == (36, 48) and fit_size((300, 100), 96) == (96, 32)
    assert np.array_equal(resize_mask(np.kron(a, np.ones((3, 3), bool)), (10, 10)), a)


# --------------------------------------------------------------------------------------------------- estimate


def _box(extents, centre) -> TexturedMesh:
    t = trimesh.creation.box(extents=extents)
    t.apply_translation(centre)
    return TexturedMesh.plain(Mesh(np.asarray(t.vertices, float), np.asarray(t.faces, np.int64)))


@pytest.fixture(scope="module")
def chair() -> Scene:
    """A chair with no mirror symmetry: seat, a tall back at the rear (-z), four legs and one armrest on
    the +x side, so front / back and left / right silhouettes differ."""
    legs = [_box((0.1, 0.7, 0.1), (x, -0.41, z)) for x in (-0.45, 0.45) for z in (-0.39, 0.39)]
    seat = _box((1.0, 0.12, 0.9), (0.0, 0.0, 0.0))
    back = _box((1.0, 1.0, 0.12), (0.0, 0.56, -0.39))
    armrest = _box((0.1, 0.1, 0.75), (0.45, 0.35, 0.0))
    return Scene([seat, back, armrest, *legs])


def _check_estimate(scene: Scene, truth: Camera, mask: np.ndarray, label: str):
    estimate = estimate_camera(scene, mask)
    error = view_angle_error(truth, estimate.camera)
    print(
        f"\n[camera estimate] {label}: truth (az, el, d) = {np.round(orbit_parameters(truth), 2)}, "
        f"estimate = {np.round(orbit_parameters(estimate.camera), 2)}, view angle error {error:.2f} deg, "
        f"IoU {estimate.iou:.4f} (coarse {estimate.coarse_iou:.3f}), {estimate.evaluations} renders, "
        f"{estimate.seconds:.2f} s"
    )
    assert estimate.iou >= 0.9, estimate
    assert error <= 10.0, estimate
    assert estimate.camera.fov_deg == 35.0
    return estimate


def test_estimate_recovers_a_known_camera(chair, tmp_path):
    truth = orbit_camera(40, 25, 3.1)
    mask = foreground_mask(chair.render(truth, (96, 128)))
    estimate = _check_estimate(chair, truth, mask, "az 40, el 25, d 3.1, 96x128 RGB render")
    again = estimate_camera(chair, mask)
    assert _same_camera(again.camera, estimate.camera, atol=0) and again.iou == estimate.iou  # deterministic
    write_camera(tmp_path / "cam.json", estimate.camera, mask.shape, silhouette_iou=estimate.iou)
    loaded, size = read_camera(tmp_path / "cam.json")
    assert size == (96, 128) and _same_camera(loaded, estimate.camera, atol=0)


def test_estimate_recovers_a_camera_from_behind_with_shifted_target(chair):
    truth = orbit_camera(230, 10, 2.8, target=(0.05, -0.04, 0.02))
    mask = foreground_mask(chair.render(truth, 112))
    _check_estimate(chair, truth, mask, "az 230, el 10, d 2.8, target shifted, 112x112 RGB render")


def test_estimate_from_a_large_rgba_cutout(chair):
    # A mask larger than the final cap (256 px): the final IoU is measured on it shrunk to 192 x 256.
    truth = orbit_camera(300, -5, 3.4)
    rgb, ids = chair.render_parts(truth, (300, 400))
    rgba = np.concatenate([rgb, np.where(ids >= 0, 255, 0).astype(np.uint8)[..., None]], axis=-1)
    mask = foreground_mask(rgba)
    assert np.array_equal(mask, ids >= 0)
    _check_estimate(chair, truth, mask, "az 300, el -5, d 3.4, 300x400 RGBA cut-out")


def test_estimate_rejects_bad_masks(chair):
    with pytest.raises(ShapeError, match="no foreground"):
        estimate_camera(chair, np.zeros((32, 32), bool))
    with pytest.raises(ShapeError, match="mask"):
        estimate_camera(chair, np.ones((32, 32, 3), bool))
