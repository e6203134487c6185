"""The reference sampler: for every raster position, the whole network on the whole
current map (N forward passes for N positions; rosinality's and TM-NET's behaviour)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from tmnet_jax.models.pixelsnail import PixelSNAIL


def sample_naive(model: PixelSNAIL, cond, key, temperature, batch: int):
    """Draw (batch, H, W) int32 maps; call inside jit (see `tmnet_jax.sampling.sample`)."""
    c = model.config

    def body(p, codes):
        i, j = p // c.width, p % c.width
        logits = model(codes, cond, deterministic=True)[:, i, j]
        code = jax.random.categorical(jax.random.fold_in(key, p), logits / temperature, axis=-1)
        return codes.at[:, i, j].set(code.astype(jnp.int32))

    return lax.fori_loop(0, c.height * c.width, body, jnp.zeros((batch, c.height, c.width), jnp.int32))
