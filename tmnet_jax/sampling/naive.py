"""The reference sampler: for every raster position, the whole network on the whole
current map (N forward passes for N positions; rosinality's and TM-NET's behaviour)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import lax

from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.sampling.draws import draw, row_keys


def sample_naive(model: PixelSNAIL, cond, key, temperature, batch: int):
    """Draw (batch, H, W) int32 maps (key: one, or one per row); call inside jit (see
    `tmnet_jax.sampling.prior.sample`)."""
    c = model.config
    keys = row_keys(key, batch)

    def body(p, codes):
        i, j = p // c.width, p % c.width
        logits = model(codes, cond, deterministic=True)[:, i, j]
        return codes.at[:, i, j].set(draw(keys, p, logits, temperature))

    return lax.fori_loop(0, c.height * c.width, body, jnp.zeros((batch, c.height, c.width), jnp.int32))
