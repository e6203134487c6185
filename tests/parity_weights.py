"""Seeded weights for the reference-parity fixtures, from a state dict's key list and shapes (NumPy only).

`scripts/make_parity_fixtures.py` fills the reference PyTorch networks with these weights and records
their outputs; the parity tests regenerate the same weights where a fixture stores only the key list
(the preset sizes, too large to commit), convert them and compare. The scales keep activations of
order one through deep stacks: weight-norm magnitudes g in [0.3, 1), directions v and plain weights
N(0, 1 / fan_in), biases within +-0.1, BatchNorm statistics near (0, 1), codebooks N(0, 1) with
positive counts.
"""

from __future__ import annotations

import math

import numpy as np


def reference_weights(shapes: list[tuple[str, tuple[int, ...]]], seed: int) -> dict[str, np.ndarray]:
    """State dict {key: array} for (key, shape) pairs in state-dict order: float32, except BatchNorm's
    `num_batches_tracked` (int64). Keys the reference computes itself (`background`) are left out."""
    rng = np.random.default_rng(seed)
    out = {}
    for key, shape in shapes:
        shape = tuple(shape)
        leaf = key.rsplit(".", 1)[-1]
        if leaf == "background":
            continue
        if leaf == "num_batches_tracked":
            out[key] = np.asarray(100, np.int64)
            continue
        if leaf in ("weight_g", "original0"):
            a = rng.uniform(0.3, 1.0, shape)
        elif leaf == "running_mean":
            a = rng.normal(0.0, 0.1, shape)
        elif leaf == "running_var":
            a = rng.uniform(0.5, 2.0, shape)
        elif leaf == "cluster_size":
            a = rng.uniform(0.5, 10.0, shape)
        elif leaf in ("embed", "embed_avg"):
            a = rng.normal(0.0, 1.0, shape)
        elif leaf == "bias":
            a = rng.uniform(-0.1, 0.1, shape)
        elif len(shape) == 1:  # a BatchNorm scale
            a = rng.uniform(0.5, 1.5, shape)
        else:  # conv / linear weights and weight-norm directions (out, in, ...) or (in, out, ...) for transposed
            a = rng.normal(0.0, 1.0 / math.sqrt(max(1, math.prod(shape[1:]))), shape)
        out[key] = a.astype(np.float32)
    return out


def pixels_to_images(pixels: np.ndarray) -> np.ndarray:
    """8-bit pixels (..., C) uint8 -> float32 images in [-1, 1] (u / 127.5 - 1), the VQ-VAE fixtures' inputs."""
    return (pixels.astype(np.float32) / np.float32(127.5) - np.float32(1.0)).astype(np.float32)
