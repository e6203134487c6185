"""Distances between two sets of feature vectors (N, D): the Fréchet distance (FID on Inception features)
and the kernel distance (KID), as the generative-model literature computes them."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from tmnet_jax.errors import ShapeError


def _features(x, name: str, min_rows: int = 2) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 2 or len(x) < min_rows:
        raise ShapeError(f"{name}: expected (N, D) features with N >= {min_rows}, got shape {x.shape}")
    if not np.isfinite(x).all():
        raise ShapeError(f"{name}: features hold NaN or infinite values")
    return x


def _check_pair(a, b, min_rows: int = 2) -> tuple[np.ndarray, np.ndarray]:
    a, b = _features(a, "a", min_rows), _features(b, "b", min_rows)
    if a.shape[1] != b.shape[1]:
        raise ShapeError(f"feature sizes differ: {a.shape[1]} and {b.shape[1]}")
    return a, b


def frechet_distance(a, b, eps: float = 1e-6) -> float:
    """The Fréchet distance between Gaussians fitted to two feature sets (N, D) and (M, D):
    |mu_a - mu_b|^2 + Tr(S_a) + Tr(S_b) - 2 Tr((S_a S_b)^1/2), covariances with N - 1 (pytorch-fid's formula;
    when the product is singular, eps is added to both diagonals, as pytorch-fid does)."""
    a, b = _check_pair(a, b)
    mu_a, mu_b = a.mean(0), b.mean(0)
    s_a, s_b = np.atleast_2d(np.cov(a, rowvar=False)), np.atleast_2d(np.cov(b, rowvar=False))
    root = scipy.linalg.sqrtm(s_a @ s_b)
    if not np.isfinite(root).all():
        offset = np.eye(len(s_a)) * eps
        root = scipy.linalg.sqrtm((s_a + offset) @ (s_b + offset))
    root = np.real(root)  # the imaginary part is numerical noise for covariance matrices
    diff = mu_a - mu_b
    return float(diff @ diff + np.trace(s_a) + np.trace(s_b) - 2.0 * np.trace(root))


def polynomial_mmd2(a: np.ndarray, b: np.ndarray) -> float:
    """The unbiased estimate of MMD^2 between two samples (m, D), (n, D) under the kernel
    k(x, y) = (x . y / D + 1)^3 (diagonal terms left out of the within-sample means)."""
    d = a.shape[1]
    k_aa = (a @ a.T / d + 1.0) ** 3
    k_bb = (b @ b.T / d + 1.0) ** 3
    k_ab = (a @ b.T / d + 1.0) ** 3
    m, n = len(a), len(b)
    within_a = (k_aa.sum() - np.trace(k_aa)) / (m * (m - 1))
    within_b = (k_bb.sum() - np.trace(k_bb)) / (n * (n - 1))
    return float(within_a + within_b - 2.0 * k_ab.mean())


def kernel_inception_distance(a, b, subsets: int = 100, subset_size: int = 1000, seed: int = 0) -> dict:
    """KID between two feature sets: the mean of `polynomial_mmd2` over `subsets` random subsets of
    min(subset_size, N, M) rows of each (drawn without replacement, seeded), with the standard deviation over
    the subsets and its standard error (std / sqrt(subsets)). Unbiased, so it can be slightly negative
    for close sets, and meaningful for the few hundred samples where FID is biased.
    Returns {"kid", "std", "stderr", "subsets", "subset_size"}."""
    a, b = _check_pair(a, b)
    size = min(int(subset_size), len(a), len(b))
    rng = np.random.default_rng(seed)
    values = np.array(
        [
            polynomial_mmd2(a[rng.choice(len(a), size, replace=False)], b[rng.choice(len(b), size, replace=False)])
            for _ in range(int(subsets))
        ]
    )
    std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
    return {
        "kid": float(values.mean()),
        "std": std,
        "stderr": std / np.sqrt(len(values)),
        "subsets": int(subsets),
        "subset_size": size,
    }
