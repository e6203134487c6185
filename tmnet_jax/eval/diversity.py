"""Texturing diversity (Table 4's measure): how different the k results of one shape are from each other."""

from __future__ import annotations

import itertools

import numpy as np

from tmnet_jax.eval.render_compare import render_lpips
from tmnet_jax.geometry.metrics import render_ssim


def pairwise_diversity(renders: list[list[np.ndarray]]) -> float:
    """Mean over pairs of results and over views of 1 - SSIM; renders[k][v] is result k's view v."""
    pairs = list(itertools.combinations(range(len(renders)), 2))
    if not pairs:
        return 0.0
    return float(
        np.mean([1.0 - render_ssim(renders[a][v], renders[b][v]) for a, b in pairs for v in range(len(renders[a]))])
    )


def pairwise_lpips(renders: list[list[np.ndarray]], model) -> float:
    """Mean over pairs of results and over views of the LPIPS distance (`tmnet_jax.models.lpips.LPIPS`);
    renders[k][v] is result k's view v, (H, W, 3) uint8 with H, W >= 16."""
    pairs = list(itertools.combinations(range(len(renders)), 2))
    if not pairs:
        return 0.0
    return float(np.mean([render_lpips(model, renders[a], renders[b]).mean() for a, b in pairs]))
