"""Assembly of independently decoded parts: exact mirror pairs and floor contact."""

from __future__ import annotations

import numpy as np
import pytest

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.assembly import (
    assemble,
    floor_gaps,
    floor_parts,
    mirror_error,
    mirror_part,
    mirror_permutation,
    symmetric_pairs,
)
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.structure import StructureLayout, structure_codes

CHAIR = get_category("chair")
LAYOUT = StructureLayout(CHAIR.num_parts)
LEGS = ("leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4")

# Each part of the synthetic chair as an axis-aligned box: (min corner, max corner).
# Legs at +-x (left = -x), +-z (front = +z); arms on top of the seat's sides.
PART_BOXES = {
    "back": ((-0.5, 0.55, -0.5), (0.5, 1.2, -0.42)),
    "seat": ((-0.5, 0.45, -0.5), (0.5, 0.55, 0.5)),
    "leg_ver_1": ((-0.5, 0.0, 0.42), (-0.42, 0.45, 0.5)),
    "leg_ver_2": ((0.42, 0.0, 0.42), (0.5, 0.45, 0.5)),
    "leg_ver_3": ((-0.5, 0.0, -0.5), (-0.42, 0.45, -0.42)),
    "leg_ver_4": ((0.42, 0.0, -0.5), (0.5, 0.45, -0.42)),
    "hand_1": ((-0.5, 0.55, -0.3), (-0.42, 0.8, 0.5)),
    "hand_2": ((0.42, 0.55, -0.3), (0.5, 0.8, 0.5)),
}
HEIGHT = 1.2


def _signed_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    tri = vertices[faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def _idx(name: str) -> int:
    return CHAIR.part_index(name)


@pytest.fixture(scope="module")
def box():
    return template_box("chair")


@pytest.fixture(scope="module")
def chair(box):
    """(part vertices (8, N, 3), exists (8,), structure codes (8, 25)) of the synthetic armchair."""
    parts = np.zeros((CHAIR.num_parts, box.num_vertices, 3))
    meshes = {}
    for name, (lo, hi) in PART_BOXES.items():
        v = np.asarray(lo) + box.vertices * (np.asarray(hi) - np.asarray(lo))
        parts[_idx(name)] = v
        meshes[name] = Mesh(v, np.asarray(box.faces), name)
    codes = structure_codes(meshes, "chair")
    return parts, np.ones(CHAIR.num_parts, dtype=bool), codes


@pytest.fixture(scope="module")
def perturbed(chair):
    """The chair as a decoder might give it: leg 1 lifted by 5% of the height, leg 2 distorted."""
    parts, exists, codes = chair
    out = parts.copy()
    out[_idx("leg_ver_1"), :, 1] += 0.05 * HEIGHT
    leg2 = out[_idx("leg_ver_2")]
    center = leg2.mean(0)
    rng = np.random.default_rng(0)
    out[_idx("leg_ver_2")] = center + (leg2 - center) * [1.3, 0.9, 0.8] + rng.normal(0.0, 0.003, leg2.shape)
    return out, exists, codes


def test_mirror_permutation_is_an_involution_onto_the_mirror(box):
    for axis in range(3):
        perm = mirror_permutation(box, axis)
        assert perm.shape == (box.num_vertices,)
        np.testing.assert_array_equal(perm[perm], np.arange(box.num_vertices))
        assert not np.array_equal(perm, np.arange(box.num_vertices))
        expected = box.vertices.copy()
        expected[:, axis] = 1.0 - expected[:, axis]
        np.testing.assert_allclose(box.vertices[perm], expected, atol=1e-12)
        assert mirror_permutation(box, axis) is perm  # cached
    with pytest.raises(ShapeError):
        mirror_permutation(box, 3)


def test_mirror_part_keeps_orientation_and_maps_template_onto_itself(box):
    for axis in range(3):
        plane = np.zeros(4)
        plane[axis], plane[3] = 1.0, -0.5
        np.testing.assert_allclose(mirror_part(box.vertices, plane, box, axis), box.vertices, atol=1e-12)
    shear = np.array([[0.3, 0.1, 0.0], [0.0, 1.0, 0.2], [0.05, 0.0, 0.6]])
    part = box.vertices @ shear + [0.2, 0.0, -0.1]  # affine: flat quads, so volume is exact
    volume = _signed_volume(part, box.faces)
    assert volume > 0
    rng = np.random.default_rng(1)
    noisy = part + rng.normal(0.0, 0.005, part.shape)
    for axis, plane in [(0, [1.0, 0, 0, 0.0]), (2, [0, 0, 2.0, 0.4]), (1, [0, -1.0, 0, 0.3])]:
        mirrored = mirror_part(part, plane, box, axis)
        assert _signed_volume(mirrored, box.faces) == pytest.approx(volume, rel=1e-9)
        # bent quads are split along the other diagonal once mirrored: equal up to that
        noisy_volume = _signed_volume(mirror_part(noisy, plane, box, axis), box.faces)
        assert noisy_volume == pytest.approx(_signed_volume(noisy, box.faces), rel=1e-2)
        # a plain reflection without the permutation turns the mesh inside out
        normal = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
        d = plane[3] / np.linalg.norm(plane[:3])
        reflected = part - 2.0 * (part @ normal + d)[:, None] * normal
        assert _signed_volume(reflected, box.faces) == pytest.approx(-volume, rel=1e-9)
        assert mirror_error(part, mirrored, plane, box, axis) == pytest.approx(0.0, abs=1e-12)
        assert mirror_error(part, part, plane, box, axis) > 0.01


def test_chair_pairs_and_floor_parts(chair):
    _, exists, codes = chair
    pairs = symmetric_pairs(codes, exists)
    assert [(p.source, p.target, p.axis) for p in pairs] == [
        (_idx("leg_ver_1"), _idx("leg_ver_2"), 0),
        (_idx("leg_ver_3"), _idx("leg_ver_4"), 0),
        (_idx("hand_1"), _idx("hand_2"), 0),
    ]
    for p in pairs:
        np.testing.assert_allclose(p.plane, [1.0, 0.0, 0.0, 0.0], atol=1e-12)
    assert sorted(floor_parts(codes, exists).tolist()) == sorted(_idx(leg) for leg in LEGS)


def test_pairs_use_snapped_plane_through_midpoint(chair):
    _, exists, codes = chair
    noisy = codes.copy()
    legs_34 = [_idx("leg_ver_3"), _idx("leg_ver_4")]
    noisy[legs_34, LAYOUT.plane] = [[-0.95, 0.1, 0.2, 0.05], [0.9, -0.2, 0.1, 0.0]]
    noisy[legs_34[1], LAYOUT.center.start] += 0.02  # partner's center shifted along x
    pair = next(p for p in symmetric_pairs(noisy, exists) if p.source == legs_34[0])
    assert pair.target == legs_34[1] and pair.axis == 0
    mid_x = 0.5 * (noisy[legs_34[0], LAYOUT.center.start] + noisy[legs_34[1], LAYOUT.center.start])
    np.testing.assert_allclose(pair.plane, [1.0, 0.0, 0.0, -mid_x], atol=1e-12)


def test_assemble_makes_pairs_exact_and_legs_touch_the_floor(box, perturbed):
    parts, exists, codes = perturbed
    l1, l2 = parts[_idx("leg_ver_1")], parts[_idx("leg_ver_2")]
    plane = np.array([1.0, 0.0, 0.0, 0.0])
    assert mirror_error(l1, l2, plane, box, 0) > 0.01
    gaps = floor_gaps(parts, exists, codes)
    assert gaps[_idx("leg_ver_1")] == pytest.approx(0.05, rel=1e-9)
    assert gaps[_idx("leg_ver_3")] == 0.0
    shape = assemble(parts, exists, codes, box)
    assert np.all(np.isfinite(shape.vertices))
    for pair in shape.pairs:
        err = mirror_error(shape.vertices[pair.source], shape.vertices[pair.target], pair.plane, box, pair.axis)
        assert err == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(
        shape.vertices[_idx("leg_ver_2")], mirror_part(shape.vertices[_idx("leg_ver_1")], plane, box, 0), atol=1e-12
    )
    assert all(g == pytest.approx(0.0, abs=1e-12) for g in floor_gaps(shape.vertices, exists, codes).values())
    # non-floor parts keep their place
    for name in ("back", "seat", "hand_1"):
        np.testing.assert_array_equal(shape.vertices[_idx(name)], parts[_idx(name)])


def test_floor_alone_drops_the_lifted_leg(box, chair):
    parts, exists, codes = chair
    parts = parts.copy()
    parts[_idx("leg_ver_1"), :, 1] += 0.05 * HEIGHT
    shape = assemble(parts, exists, codes, box, mirror=False)
    lows = shape.vertices[[_idx(leg) for leg in LEGS], :, 1].min(axis=1)
    np.testing.assert_allclose(lows, 0.0, atol=1e-12)  # median of (0.06, 0, 0, 0) is the true floor
    np.testing.assert_allclose(shape.vertices[_idx("leg_ver_1"), :, 0], parts[_idx("leg_ver_1"), :, 0])
    untouched = assemble(parts, exists, codes, box, mirror=False, floor=False)
    np.testing.assert_array_equal(untouched.vertices, parts)


def test_absent_hands_are_skipped(box, chair):
    parts, _, codes = chair
    exists = np.ones(CHAIR.num_parts, dtype=bool)
    hands = [_idx("hand_1"), _idx("hand_2")]
    exists[hands] = False
    garbage = parts.copy()
    garbage[hands] = np.nan  # absent parts may hold anything
    shape = assemble(garbage, exists, codes, box)
    assert not np.isnan(shape.vertices).any()
    assert not shape.vertices[hands].any()
    assert all(p.source not in hands and p.target not in hands for p in shape.pairs)
    assert len(shape.pairs) == 2
    v, f = shape.merged()
    assert v.shape == (6 * box.num_vertices, 3) and f.shape == (6 * len(box.faces), 3)
    assert f.max() == len(v) - 1
    np.testing.assert_array_equal(v[: box.num_vertices], parts[_idx("back")])
    volumes = [_signed_volume(v, f[k * len(box.faces) : (k + 1) * len(box.faces)]) for k in range(6)]
    assert min(volumes) > 0


def test_bad_input_raises_shape_error(box, chair):
    parts, exists, codes = chair
    with pytest.raises(ShapeError):
        assemble(parts[:, :-1], exists, codes, box)  # wrong vertex count
    with pytest.raises(ShapeError):
        assemble(parts, exists[:-1], codes, box)
    with pytest.raises(ShapeError):
        assemble(parts, exists, codes[:, :-1], box)
    with pytest.raises(ShapeError):
        assemble(parts, np.zeros(CHAIR.num_parts, dtype=bool), codes, box)  # no existing part
    bad = parts.copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(ShapeError):
        assemble(bad, exists, codes, box)
    with pytest.raises(ShapeError):
        mirror_part(parts[0], [0.0, 0.0, 0.0, 1.0], box, 0)  # no plane normal
    with pytest.raises(ShapeError):
        mirror_part(parts[0, :10], [1.0, 0.0, 0.0, 0.0], box, 0)
