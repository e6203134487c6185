import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.acap import (
    FeatureNormalizer,
    acap_features,
    deformation_gradients,
    features_to_gradients,
    polar_decomposition,
    reconstruct_vertices,
    rotation_log,
)
from tmnet_jax.geometry.topology import rodrigues

IDENTITY = np.array([0, 0, 0, 1, 0, 0, 1, 0, 1], dtype=float)


def _rotation(axis, angle):
    axis = np.asarray(axis, float)
    return rodrigues(axis / np.linalg.norm(axis) * angle)


def test_template_has_identity_features(chair_box):
    f = acap_features(chair_box.vertices, "chair")
    assert f.shape == (2168, 9)
    np.testing.assert_allclose(f, np.broadcast_to(IDENTITY, f.shape), atol=1e-10)


def test_rigid_motion_gives_rotation_only(chair_box):
    rot = _rotation([1, 2, -0.5], 0.7)
    v = chair_box.vertices @ rot.T + [5.0, -1.0, 2.0]
    f = acap_features(v)
    np.testing.assert_allclose(f[:, 3:], np.broadcast_to(IDENTITY[3:], (2168, 6)), atol=1e-9)
    np.testing.assert_allclose(features_to_gradients(f), np.broadcast_to(rot, (2168, 3, 3)), atol=1e-9)
    rebuilt = reconstruct_vertices(f, "chair", center=v.mean(0))
    np.testing.assert_allclose(rebuilt, v, atol=1e-8)


def test_uniform_scale_and_affine_deformations(chair_box):
    f = acap_features(chair_box.vertices * 2.5)
    np.testing.assert_allclose(f[:, [3, 6, 8]], 2.5, atol=1e-9)
    a = np.array([[0.3, 0.1, 0.0], [0.0, 1.2, 0.2], [0.05, 0.0, 0.5]])
    v = chair_box.vertices @ a.T
    rebuilt = reconstruct_vertices(acap_features(v), center=v.mean(0))
    diag = np.linalg.norm(v.max(0) - v.min(0))
    assert np.linalg.norm(rebuilt - v, axis=1).mean() < 1e-4 * diag


@pytest.mark.slow
def test_round_trip_on_registered_boxes(registered_targets):
    """reconstruct(acap(V)) placed by its center: mean vertex error <= 2e-3 of the diagonal."""
    for label, _, v in registered_targets:
        diag = np.linalg.norm(v.max(0) - v.min(0))
        rebuilt = reconstruct_vertices(acap_features(v), center=v.mean(0))
        error = np.linalg.norm(rebuilt - v, axis=1).mean() / diag
        assert error <= 2e-3, (label, error)
        plain = reconstruct_vertices(acap_features(v), center=v.mean(0), refine=0)
        assert error <= np.linalg.norm(plain - v, axis=1).mean() / diag + 1e-12, label


def test_reconstruction_places_by_center(chair_box):
    v = chair_box.vertices * [0.5, 1.0, 0.3]
    out = reconstruct_vertices(acap_features(v), center=[1.0, 2.0, 3.0])
    np.testing.assert_allclose(out.mean(0), [1.0, 2.0, 3.0], atol=1e-12)
    np.testing.assert_allclose(reconstruct_vertices(acap_features(v)).mean(0), 0.0, atol=1e-12)


def test_shape_errors():
    with pytest.raises(ShapeError, match=r"\(2168, 9\)"):
        reconstruct_vertices(np.zeros((10, 9)))
    with pytest.raises(ShapeError, match="NaN"):
        reconstruct_vertices(np.full((2168, 9), np.nan))
    with pytest.raises(ShapeError, match=r"\(2168, 3\)"):
        acap_features(np.zeros((5, 3)))


def test_deformation_gradient_uses_the_normal_term(chair_box):
    """A flat 1-ring is singular without the normal term; with it T is finite everywhere."""
    flat = chair_box.vertices.copy()
    flat[:, 2] = 0.0  # crush the box into a plane: front and back faces coincide
    t = deformation_gradients(flat, chair_box)
    assert np.isfinite(t).all()


matrices = st.lists(st.floats(-3, 3, allow_nan=False), min_size=9, max_size=9).map(lambda x: np.array(x).reshape(3, 3))


@settings(max_examples=200, deadline=None)
@given(matrices)
def test_polar_decomposition_properties(t):
    r, s = polar_decomposition(t[None])
    r, s = r[0], s[0]
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-8)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-8)
    np.testing.assert_allclose(s, s.T, atol=1e-12)
    if abs(np.linalg.det(t)) > 1e-3:
        np.testing.assert_allclose(r @ s, t, atol=1e-7)


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3), st.floats(0.0, np.pi - 1e-3))
def test_rotation_log_inverts_rodrigues(axis, angle):
    axis = np.array(axis)
    if np.linalg.norm(axis) < 1e-3:
        axis = np.array([0.0, 0.0, 1.0])
    rotvec = axis / np.linalg.norm(axis) * angle
    log = rotation_log(rodrigues(rotvec)[None])[0]
    np.testing.assert_allclose(log, -log.T, atol=1e-9)
    recovered = np.array([log[2, 1], log[0, 2], log[1, 0]])
    np.testing.assert_allclose(recovered, rotvec, atol=1e-6)


def test_rotation_log_at_pi():
    rotvec = np.array([0.0, 1.0, 0.0]) * np.pi
    log = rotation_log(rodrigues(rotvec)[None])[0]
    assert abs(np.linalg.norm([log[2, 1], log[0, 2], log[1, 0]]) - np.pi) < 1e-6
    np.testing.assert_allclose(rodrigues(np.array([log[2, 1], log[0, 2], log[1, 0]])), rodrigues(rotvec), atol=1e-6)


def test_normalizer_maps_training_range_and_inverts(registered_targets):
    feats = [acap_features(v) for _, _, v in registered_targets]
    norm = FeatureNormalizer.fit(feats)
    x = np.concatenate(feats)
    y = norm.normalize(x)
    assert y[:, :3].min() == pytest.approx(-0.95) and y[:, :3].max() == pytest.approx(0.95)
    assert y[:, 3:].min() == pytest.approx(-0.95) and y[:, 3:].max() == pytest.approx(0.95)
    np.testing.assert_allclose(norm.denormalize(y), x, atol=1e-12)
    assert FeatureNormalizer.from_dict(norm.to_dict()) == norm
    authors = FeatureNormalizer.authors_chair()
    assert authors.normalize(np.array([[-3.14214, 0, 0, -6.70715, 0, 0, 0, 0, 14.3377]]))[
        0, [0, 4, 8]
    ] == pytest.approx([-0.95, -0.95 + 1.9 * 6.70715 / (14.3377 + 6.70715), 0.95])
    with pytest.raises(ShapeError):
        FeatureNormalizer.fit(np.zeros((0, 9)))


@pytest.mark.parametrize("scale", [1.870178346179853e-161, 1e-300, 1e200])
def test_polar_decomposition_of_tiny_and_huge_matrices(scale):
    """T^T T of a tiny T is subnormal (and of a huge one infinite): R must stay a rotation all the same."""
    t = np.zeros((3, 3))
    t[2, 2] = scale
    t2 = np.diag([1.0, 2.0, 3.0]) * scale
    for m in (t, t2):
        r, s = polar_decomposition(m[None])
        np.testing.assert_allclose(r[0] @ r[0].T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r[0]) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r[0] @ s[0], t2, rtol=1e-12)
