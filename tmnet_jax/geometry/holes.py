"""Holes in a part's texture: the transparent components of one atlas patch.

A hole is a 4-connected region of texels whose alpha is below ALPHA_THRESHOLD (one half), at least
MIN_HOLE_FRACTION of the patch in area (0.2 %: about 8 texels of a 64 x 64 patch), so that the specks a
decoder leaves along edges are not counted. A chair back's slats are its front patch's holes: a back with
four slats has three (or five, when the outer gaps open onto the edge) transparent components there.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.box import PATCH_NAMES

ALPHA_THRESHOLD = 0.5
MIN_HOLE_FRACTION = 0.002
HOLE_PATCH = "front"  # the patch a part's holes are counted on (a chair back's slats show there)


def patch_alpha(patches: np.ndarray, patch: str = HOLE_PATCH) -> np.ndarray | None:
    """The alpha (l, l) in [0, 1] of one named patch of patches (6, l, l, C): uint8 texels, or floats in [-1, 1]
    (decoder outputs); None for RGB patches (C = 3), which have no alpha."""
    patches = np.asarray(patches)
    if patches.ndim != 4 or patches.shape[0] != 6 or patches.shape[-1] not in (3, 4):
        raise ShapeError(f"patch_alpha: (6, l, l, 3 or 4) patches expected, got {patches.shape}")
    if patches.shape[-1] == 3:
        return None
    alpha = patches[PATCH_NAMES.index(patch), ..., 3]
    if patches.dtype == np.uint8:
        return alpha.astype(np.float64) / 255.0
    return (alpha.astype(np.float64) + 1.0) / 2.0


def transparent_components(
    alpha: np.ndarray, threshold: float = ALPHA_THRESHOLD, min_fraction: float = MIN_HOLE_FRACTION
) -> int:
    """Number of 4-connected regions of alpha (H, W) in [0, 1] below threshold whose area is at least
    min_fraction of H x W texels."""
    from scipy.ndimage import label

    alpha = np.asarray(alpha)
    if alpha.ndim != 2:
        raise ShapeError(f"transparent_components: an (H, W) alpha map expected, got {alpha.shape}")
    labels, count = label(alpha < threshold)
    if count == 0:
        return 0
    areas = np.bincount(labels.ravel())[1:]
    return int((areas >= min_fraction * alpha.size).sum())


def hole_count(patches: np.ndarray, patch: str = HOLE_PATCH) -> int:
    """`transparent_components` of one patch of a part's patches (6, l, l, C) (0 for RGB patches)."""
    alpha = patch_alpha(patches, patch)
    return 0 if alpha is None else transparent_components(alpha)


def count_distribution(counts: list[int]) -> dict[str, object]:
    """{"shapes", "holey_fraction" (share with at least one hole), "counts": {"0": share, "1": share, ...}} of
    hole counts (empty: zeros and an empty distribution)."""
    n = len(counts)
    shares = {str(k): v / n for k, v in sorted(Counter(counts).items())} if n else {}
    return {"shapes": n, "holey_fraction": sum(c > 0 for c in counts) / n if n else 0.0, "counts": shares}


def total_variation(p: dict[str, float], q: dict[str, float]) -> float:
    """Total variation distance, one half of the L1 distance, between two distributions {outcome: share}."""
    return 0.5 * float(sum(abs(p.get(k, 0.0) - q.get(k, 0.0)) for k in set(p) | set(q)))


def total_variation_floor(reference: list[int], n: int, draws: int = 1000, seed: int = 0) -> dict[str, float]:
    """The total variation distance a model that draws exactly the reference's distribution would show by chance
    with n samples: the TVD between n counts drawn with replacement from `reference` and `reference`'s own
    distribution, over `draws` seeded draws: {"median", "p90", "n", "draws"}. A measured distance near the
    median is as close as n samples can show."""
    if not reference or n < 1:
        return {"median": 0.0, "p90": 0.0, "n": n, "draws": 0}
    rng = np.random.default_rng(seed)
    target = count_distribution(reference)["counts"]
    pool = np.asarray(reference)
    tvd = [total_variation(count_distribution(rng.choice(pool, n).tolist())["counts"], target) for _ in range(draws)]
    return {"median": float(np.median(tvd)), "p90": float(np.quantile(tvd, 0.9)), "n": n, "draws": draws}
