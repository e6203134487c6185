"""The procedural cars: determinism, frame facts, closed outward-wound parts, textures and variety."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tmnet_jax.data.procedural.cars import STYLES, car_shape
from tmnet_jax.geometry.categories import get_category

WHEELS = ("left_front_wheel", "right_front_wheel", "left_back_wheel", "right_back_wheel")


@pytest.fixture(scope="module")
def cars():
    return [car_shape(7, index, texture_size=64) for index in range(12)]


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def test_same_seed_and_index_give_identical_cars():
    one, two = car_shape(3, 5, texture_size=64), car_shape(3, 5, texture_size=64)
    assert one.style == two.style and one.params == two.params
    for name in one.geometry:
        for x, y in zip(one.geometry[name], two.geometry[name]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(one.images[name], two.images[name])
    other = car_shape(3, 6, texture_size=64)
    assert other.params != one.params
    assert not np.array_equal(other.images["body"], one.images["body"])


def test_every_car_has_the_seven_category_parts(cars):
    for car in cars:
        assert set(car.geometry) == set(get_category("car").parts)
        assert set(car.images) == set(car.materials) == set(car.geometry)


def test_frame_wheels_on_the_ground_left_right_front_back(cars):
    for car in cars:
        g = {name: mesh[0] for name, mesh in car.geometry.items()}
        for name in WHEELS:
            assert abs(g[name][:, 1].min()) < 0.01, name
        body = g["body"]
        assert body[:, 1].min() > 0.05  # the body floats at its ride height
        for side in ("left", "right"):
            sign = -1.0 if side == "left" else 1.0
            for name in (f"{side}_front_wheel", f"{side}_back_wheel", f"{side}_mirror"):
                assert np.all(sign * g[name][:, 0] > 0), name
            assert g[f"{side}_front_wheel"][:, 2].mean() > g[f"{side}_back_wheel"][:, 2].mean() + 1.5
            mirror = g[f"{side}_mirror"]
            assert mirror[:, 1].min() > g[f"{side}_front_wheel"][:, 1].max()
            assert np.abs(mirror[:, 0]).max() > np.abs(body[:, 0]).max()  # sticks out beside the body
        # wheels sit under the body's length, within its width
        for name in WHEELS:
            assert body[:, 2].min() < g[name][:, 2].min() and g[name][:, 2].max() < body[:, 2].max()
            assert np.abs(g[name][:, 0]).max() < np.abs(body[:, 0]).max() + 0.03


def test_parts_are_closed_and_wound_outwards(cars):
    for car in cars[:4]:
        for name, (v, f, uv) in car.geometry.items():
            assert f.min() >= 0 and f.max() < len(v), name
            assert v.shape[1] == 3 and uv.shape == (len(v), 2) and np.isfinite(uv).all() and np.isfinite(v).all()
            lo, hi = v.min(0), v.max(0)
            volume = _signed_volume(v, f)
            assert 0.3 * np.prod(hi - lo) < volume <= np.prod(hi - lo), name
            # the signed volume does not depend on the origin only if the surface is closed
            assert _signed_volume(v + [1.0, -2.0, 3.0], f) == pytest.approx(volume, rel=1e-6), name
            a, b, c = (v[f[:, k]] for k in range(3))
            normals = np.cross(b - a, c - a)
            keep = np.linalg.norm(normals, axis=1) > 1e-12
            outward = np.einsum("ij,ij->i", normals, (a + b + c) / 3 - 0.5 * (lo + hi))[keep] > 0
            assert outward.mean() > 0.9, name


def test_images_are_opaque_rgba_and_params_serialise(cars):
    for car in cars[:3]:
        for image in car.images.values():
            assert image.shape == (64, 64, 4) and image.dtype == np.uint8
            assert np.all(image[..., 3] == 255)
        assert json.loads(json.dumps(car.params))["style"] == car.style
        assert car.style in STYLES


def test_body_texture_has_sharp_features(cars):
    body = cars[0].images["body"][..., :3].astype(int)
    # many large jumps between neighbouring texels: windows, lights and plates are hard-edged
    jumps = np.abs(np.diff(body, axis=1)).sum(-1) > 120
    assert jumps.mean() > 0.01


def test_variety_over_a_dozen_cars(cars):
    assert len({car.style for car in cars}) >= 3
    paints = {tuple(car.params["paint"]) for car in cars}
    assert len(paints) >= 6
    lengths = [car.params["length"] for car in cars]
    assert max(lengths) - min(lengths) > 0.4
    assert len({car.params["rim_pattern"] for car in cars}) >= 3
