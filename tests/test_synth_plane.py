"""The procedural aeroplanes: determinism, part names, frame, mesh validity, textures and variety."""

from __future__ import annotations

import json
from functools import lru_cache

import numpy as np
import pytest

from tmnet_jax.data.procedural.planes import STYLES, PlaneParams, plane_shape
from tmnet_jax.geometry.categories import get_category

SIZE = 32  # small textures keep the tests fast; geometry does not depend on the size
ENGINES = ("left_engine1", "right_engine1", "left_engine2", "right_engine2")
GEAR = {"front_gear", "left_gear", "right_gear"}


@lru_cache(maxsize=None)
def _shape(index: int, seed: int = 0):
    return plane_shape(seed, index, SIZE)


def _signed_volume(v: np.ndarray, f: np.ndarray) -> float:
    return float(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6.0)


def test_deterministic_per_seed_and_index():
    a, b = plane_shape(3, 5, SIZE), plane_shape(3, 5, SIZE)
    assert a.params == b.params and a.style == b.style and list(a.geometry) == list(b.geometry)
    for name in a.geometry:
        for x, y in zip(a.geometry[name], b.geometry[name]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a.images[name], b.images[name])
    c = plane_shape(3, 6, SIZE)
    assert c.params != a.params
    assert not np.array_equal(c.geometry["body"][0], a.geometry["body"][0])
    assert plane_shape(4, 5, SIZE).params != a.params


@pytest.mark.parametrize("index", range(12))
def test_parts_and_frame(index):
    shape = _shape(index)
    parts = set(shape.geometry)
    assert parts <= set(get_category("plane").parts)
    assert {"body", "left_wing", "right_wing", "up_tail"} <= parts
    engines = {e for e in ENGINES if e in parts}
    assert engines in (set(), {"left_engine1", "right_engine1"}, set(ENGINES))
    assert shape.params["engines"] == len(engines)
    assert parts & GEAR in (set(), GEAR)
    assert set(shape.images) == set(shape.materials) == parts

    lowest = min(float(v[:, 1].min()) for v, _, _ in shape.geometry.values())
    assert abs(lowest) < 0.01
    if GEAR <= parts:
        for g in GEAR:
            assert abs(float(shape.geometry[g][0][:, 1].min())) < 0.01  # every wheel on the ground
    for name, (v, _, _) in shape.geometry.items():
        if name.startswith("left_"):
            assert v[:, 0].mean() < 0 and v[:, 0].max() < 0.05 * shape.params["length"]
        if name.startswith("right_"):
            assert v[:, 0].mean() > 0 and v[:, 0].min() > -0.05 * shape.params["length"]
    body = shape.geometry["body"][0]
    for side in ("left_wing", "right_wing"):
        assert body[:, 2].max() > shape.geometry[side][0][:, 2].mean()
    fin = shape.geometry["up_tail"][0]
    assert fin[:, 1].mean() > body[:, 1].mean()
    assert fin[:, 2].mean() < body[:, 2].mean()  # the fin is at the back


@pytest.mark.parametrize("index", range(12))
def test_meshes_closed_outward_and_textures(index):
    shape = _shape(index)
    for name, (v, f, uv) in shape.geometry.items():
        assert v.ndim == 2 and v.shape[1] == 3 and np.isfinite(v).all()
        assert f.ndim == 2 and f.shape[1] == 3 and f.min() >= 0 and f.max() < len(v)
        assert uv.shape == (len(v), 2) and np.isfinite(uv).all()
        assert _signed_volume(v, f) > 0, name
        # closed: after welding coincident vertices every edge is shared by exactly two faces
        _, weld = np.unique(np.round(v, 9), axis=0, return_inverse=True)
        wf = weld.reshape(-1)[f]
        wf = wf[(wf[:, 0] != wf[:, 1]) & (wf[:, 1] != wf[:, 2]) & (wf[:, 0] != wf[:, 2])]
        edges = np.sort(np.concatenate([wf[:, [0, 1]], wf[:, [1, 2]], wf[:, [2, 0]]]), 1)
        _, counts = np.unique(edges, axis=0, return_counts=True)
        assert (counts == 2).all(), name
        img = shape.images[name]
        assert img.shape == (SIZE, SIZE, 4) and img.dtype == np.uint8 and (img[..., 3] == 255).all()
        assert isinstance(shape.materials[name], str) and shape.materials[name]
    json.dumps(shape.params)
    assert set(shape.params) == set(PlaneParams.__dataclass_fields__)
    assert shape.style in STYLES


def test_body_texture_has_a_livery():
    img = plane_shape(0, 0, 256).images["body"][..., :3].astype(int)
    colours = {tuple(c) for c in img.reshape(-1, 3)}
    assert len(colours) >= 3  # body colour, windows and at least one livery colour
    dark = (img.sum(-1) < 150).mean()
    assert 0.002 < dark < 0.3


def test_variety():
    styles = {_shape(i).style for i in range(12)}
    assert len(styles) >= 3
    engine_counts = {plane_shape(0, i, SIZE).params["engines"] for i in range(30)}
    assert engine_counts == {0, 2, 4}
    assert len({plane_shape(0, i, SIZE).style for i in range(30)}) == len(STYLES)
    gear = {GEAR <= set(_shape(i).geometry) for i in range(12)}
    assert gear == {True, False}
