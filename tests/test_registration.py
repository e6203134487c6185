import numpy as np
import pytest
import scipy.sparse as sp

from tmnet_jax.errors import InvalidMeshError, UnknownCategoryError
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.box import box_for_grid
from tmnet_jax.geometry.fitting import fit_box
from tmnet_jax.geometry.metrics import chamfer_distance
from tmnet_jax.geometry.registration import RegistrationConfig, _Problem, register_box, register_to_mesh
from tmnet_jax.geometry.topology import skew


def test_registration_fits_analytic_targets(registered_targets, chair_box):
    """Mean symmetric surface-to-surface Chamfer < 1% of the target's diagonal, at every size and place."""
    for label, target, vertices in registered_targets:
        c = chamfer_distance(vertices, chair_box.faces, target.vertices, target.faces).relative(target.diagonal)
        assert c.symmetric < 0.01, (label, c)
        assert np.isfinite(vertices).all()


def test_registration_is_scale_and_translation_equivariant(chair_box):
    target = P.tapered_bent_box()
    a = register_to_mesh(target, chair_box).vertices
    moved = type(target)(target.vertices * 7.0 + [3.0, -2.0, 1.0], target.faces, "moved")
    b = register_to_mesh(moved, chair_box).vertices
    # equal up to the CG tolerance, which compounds over 40 iterations
    np.testing.assert_allclose((b - [3.0, -2.0, 1.0]) / 7.0, a, atol=2e-3 * target.diagonal)


def test_normal_equations_match_explicit_least_squares():
    """The block-assembled normal matrix equals A^T A of the energy written row by row."""
    box = box_for_grid((3, 4, 3))
    prob = _Problem(box)
    rng = np.random.default_rng(1)
    n = prob.n
    rest = rng.normal(size=(len(prob.src), 3))
    targets = rng.normal(size=(n, 3))
    normals = rng.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    w1, w2, w4, wr = 7.0, 100.0, 40.0, 1.0
    cov_w = rng.random(n)
    cov_s = rng.normal(size=(n, 3))
    a, b = prob.system(rest, targets, normals, w1, w2, w4, wr, (cov_w, cov_s))
    rows, rhs = [], []
    for i in range(n):
        r = np.zeros(6 * n)
        r[3 * i : 3 * i + 3] = np.sqrt(w1) * normals[i]
        rows.append(r)
        rhs.append(np.sqrt(w1) * normals[i] @ targets[i])
        for c in range(3):
            r = np.zeros(6 * n)
            r[3 * i + c] = np.sqrt(w2)
            rows.append(r)
            rhs.append(np.sqrt(w2) * targets[i, c])
            r = np.zeros(6 * n)
            r[3 * n + 3 * i + c] = np.sqrt(wr)
            rows.append(r)
            rhs.append(0.0)
            r = np.zeros(6 * n)
            r[3 * i + c] = np.sqrt(cov_w[i])
            rows.append(r)
            rhs.append(cov_s[i, c] / np.sqrt(cov_w[i]))
    for k, (i, j) in enumerate(zip(prob.src, prob.dst)):
        e = rest[k]
        for c in range(3):
            r = np.zeros(6 * n)
            r[3 * i + c] += 1.0
            r[3 * j + c] -= 1.0
            r[3 * n + 3 * j : 3 * n + 3 * j + 3] += skew(e)[c]
            s = np.sqrt(w4 * prob.count[k])
            rows.append(s * r)
            rhs.append(s * e[c])
    A = np.array(rows)
    y = np.array(rhs)
    np.testing.assert_allclose(a.toarray(), A.T @ A, atol=1e-9)
    np.testing.assert_allclose(b, A.T @ y, atol=1e-9)
    assert sp.issparse(a)


def test_oriented_fit_recovers_a_rotated_box():
    angle = np.deg2rad(30.0)
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    target = P.box((0.2, 1.0, 0.5))
    v = target.vertices @ rot.T + [1.0, 2.0, 3.0]
    frame = fit_box(v, oriented=True)
    np.testing.assert_allclose(np.sort(frame.extents), [0.2, 0.5, 1.0], atol=1e-6)
    np.testing.assert_allclose(frame.center, [1.0, 2.0, 3.0], atol=1e-6)
    assert np.linalg.det(frame.axes) == pytest.approx(1.0)
    assert abs(frame.axes[1, 1]) == pytest.approx(1.0)  # the box's y axis stays up
    aligned = fit_box(v)
    assert np.prod(aligned.extents) > 1.3 * np.prod(frame.extents)


def test_oriented_registration_of_a_rotated_slab(chair_box):
    angle = np.deg2rad(35.0)
    rot = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    slab = P.curved_slab()
    target = type(slab)(slab.vertices @ rot.T, slab.faces, "rotated_slab")
    v = register_to_mesh(target, chair_box, RegistrationConfig(oriented=True)).vertices
    c = chamfer_distance(v, chair_box.faces, target.vertices, target.faces).relative(target.diagonal)
    assert c.symmetric < 0.01


def test_authors_energy_without_coverage_still_fits_convex_targets(chair_box):
    target = P.cylinder(0.1, 0.8)
    v = register_to_mesh(target, chair_box, RegistrationConfig(w_coverage=0.0)).vertices
    c = chamfer_distance(v, chair_box.faces, target.vertices, target.faces).relative(target.diagonal)
    assert c.symmetric < 0.005


def test_register_box_api_and_polygon_faces():
    cube = P.box((0.4, 0.3, 0.2))
    # the same cube as quads: polygon faces are triangulated
    quads = np.array([[0, 1, 3, 2], [4, 6, 7, 5], [0, 4, 5, 1], [2, 3, 7, 6], [0, 2, 6, 4], [1, 5, 7, 3]])
    corners = np.array([[x, y, z] for x in (-0.2, 0.2) for y in (-0.15, 0.15) for z in (-0.1, 0.1)])
    v = register_box(corners, quads, "chair", RegistrationConfig(iterations=5))
    assert v.shape == (2168, 3)
    np.testing.assert_allclose(v.min(0), corners.min(0), atol=2e-3)
    np.testing.assert_allclose(v.max(0), corners.max(0), atol=2e-3)
    assert cube.faces.shape[1] == 3


@pytest.mark.parametrize(
    "vertices, faces, message",
    [
        (np.zeros((0, 3)), np.zeros((0, 3), int), "empty"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]]), np.array([[0, 1, 2]]), "NaN or infinite"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, np.inf, 0]]), np.array([[0, 1, 2]]), "NaN or infinite"),
        (np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]]), np.array([[0, 1, 2]]), "degenerate"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.zeros((0, 3), int), "no faces"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]]), np.array([[0, 1, 5]]), "face indices"),
    ],
)
def test_bad_input_raises_one_clear_line(vertices, faces, message):
    with pytest.raises(InvalidMeshError, match=message) as info:
        register_box(vertices, faces, "chair", source="parts/back.obj")
    text = str(info.value)
    assert text.startswith("parts/back.obj: ") and "\n" not in text


def test_unknown_category():
    cube = P.box()
    with pytest.raises(UnknownCategoryError, match="'sofa'"):
        register_box(cube.vertices, cube.faces, "sofa")
