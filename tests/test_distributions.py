"""Fréchet and kernel distances between feature sets, against their closed forms."""

import numpy as np
import pytest

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.distributions import frechet_distance, kernel_inception_distance, polynomial_mmd2


@pytest.fixture(scope="module")
def features():
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(16, 16))
    return rng.normal(size=(500, 16)) @ mixing + rng.normal(size=16)


def test_frechet_distance_of_a_set_to_itself_is_zero(features):
    trace = 2 * np.trace(np.cov(features, rowvar=False))
    assert abs(frechet_distance(features, features)) <= 1e-6 * trace


def test_frechet_distance_of_a_shifted_copy_is_the_squared_shift(features):
    shift = np.linspace(-1.0, 2.0, 16)
    np.testing.assert_allclose(frechet_distance(features, features + shift), shift @ shift, rtol=1e-6)


def test_frechet_distance_of_a_scaled_copy(features):
    # b = 2a + c: S_b = 4 S_a, (S_a S_b)^1/2 = 2 S_a, so FD = |mu_a - mu_b|^2 + Tr(S_a)
    shift = np.full(16, 0.5)
    scaled = 2.0 * features + shift
    diff = features.mean(0) - scaled.mean(0)
    expected = diff @ diff + np.trace(np.cov(features, rowvar=False))
    np.testing.assert_allclose(frechet_distance(features, scaled), expected, rtol=1e-6)


def test_frechet_distance_in_one_dimension():
    rng = np.random.default_rng(1)
    a, b = rng.normal(1.0, 2.0, (300, 1)), rng.normal(-0.5, 0.5, (200, 1))
    expected = (a.mean() - b.mean()) ** 2 + (a.std(ddof=1) - b.std(ddof=1)) ** 2
    np.testing.assert_allclose(frechet_distance(a, b), expected, rtol=1e-9)


def _mmd2_by_loops(a, b):
    d = a.shape[1]

    def k(x, y):
        return (x @ y / d + 1.0) ** 3

    m, n = len(a), len(b)
    aa = sum(k(a[i], a[j]) for i in range(m) for j in range(m) if i != j) / (m * (m - 1))
    bb = sum(k(b[i], b[j]) for i in range(n) for j in range(n) if i != j) / (n * (n - 1))
    ab = sum(k(a[i], b[j]) for i in range(m) for j in range(n)) / (m * n)
    return aa + bb - 2 * ab


def test_polynomial_mmd_matches_its_definition():
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(12, 5)), rng.normal(0.3, 1.2, size=(9, 5))
    np.testing.assert_allclose(polynomial_mmd2(a, b), _mmd2_by_loops(a, b), rtol=1e-12)


def test_kid_uses_every_row_when_the_subset_covers_the_sets(features):
    other = features[::-1] * 1.5
    kid = kernel_inception_distance(features, other, subsets=3, subset_size=10_000)
    assert kid["subset_size"] == 500 and kid["std"] < 1e-9 * abs(kid["kid"])
    np.testing.assert_allclose(kid["kid"], polynomial_mmd2(features, other), rtol=1e-9)


def test_kid_separates_distributions_and_reports_its_error(features):
    rng = np.random.default_rng(3)
    same = rng.permutation(features)
    near = kernel_inception_distance(features[:250], same[250:], subsets=20, subset_size=100)
    far = kernel_inception_distance(features, features + 3.0, subsets=20, subset_size=100)
    assert far["kid"] > 20 * max(abs(near["kid"]), near["stderr"]) and far["stderr"] > 0
    np.testing.assert_allclose(far["stderr"], far["std"] / np.sqrt(20))


def test_bad_features_are_shape_errors(features):
    with pytest.raises(ShapeError, match="feature sizes differ"):
        frechet_distance(features, features[:, :3])
    with pytest.raises(ShapeError, match="NaN"):
        kernel_inception_distance(features, np.full((5, 16), np.nan))
    with pytest.raises(ShapeError, match="N >= 2"):
        frechet_distance(features[:1], features)
