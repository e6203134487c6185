"""Dropout whose mask comes from a counter hash instead of JAX's threefry generator.

On a CPU, `jax.random.bernoulli` costs about 10 ns per element (threefry, with any key type or bit width), which
made the dropout on a PixelSNAIL's attention probabilities (B x heads x n x n elements) a third of its training
step. Here each element's 32-bit word is a strong integer hash (Wellons' lowbias32, twice) of its position in the
array and a per-call seed drawn from the dropout key, computed inside XLA's elementwise fusion: the same Bernoulli
masks in distribution, deterministic for a key, at a small fraction of the cost.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx


def _lowbias32(x):
    """Chris Wellons' lowbias32 integer hash, uint32 -> uint32 (a bijection)."""
    x = x ^ (x >> 16)
    x = x * jnp.uint32(0x7FEB352D)
    x = x ^ (x >> 15)
    x = x * jnp.uint32(0x846CA68B)
    return x ^ (x >> 16)


def hash_bits(key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Pseudo-random uint32 words of `shape`: a hash of each element's row-major index and a seed drawn from `key`.
    Indices wrap at 2^32 elements."""
    seed = _lowbias32(jax.random.bits(key, (), jnp.uint32))
    index = jnp.zeros(shape, jnp.uint32)
    stride = 1
    for axis in reversed(range(len(shape))):
        index = index + jax.lax.broadcasted_iota(jnp.uint32, shape, axis) * jnp.uint32(stride % (1 << 32))
        stride *= shape[axis]
    return _lowbias32(_lowbias32(index ^ seed) + seed)


def keep_mask(key: jax.Array, rate: float, shape: tuple[int, ...]) -> jax.Array:
    """Booleans of `shape`, each True with probability 1 - rate (to within 2^-32)."""
    threshold = min(int(round(rate * 2.0**32)), 2**32 - 1)
    return hash_bits(key, shape) >= jnp.uint32(threshold)


class Dropout(nnx.Module):
    """`nnx.Dropout(rate)` with `keep_mask`: x (...) -> x * mask / (1 - rate) in training, x when deterministic or
    rate is 0. The key comes from `rngs.dropout()`, as flax's."""

    def __init__(self, rate: float):
        if not 0.0 <= rate < 1.0:
            raise ValueError(f"dropout rate must be in [0, 1), got {rate}")
        self.rate = rate

    def __call__(self, x, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        if deterministic or self.rate == 0.0:
            return x
        if rngs is None:
            raise ValueError("Dropout in training mode needs rngs with a 'dropout' stream")
        keep = keep_mask(rngs.dropout(), self.rate, x.shape)
        return jnp.where(keep, x / jnp.asarray(1.0 - self.rate, x.dtype), jnp.zeros((), x.dtype))
