"""How a sampler draws position p's codes: row b of a batch with the Gumbel noise of fold_in(row_key_b, p), so
that a map's codes depend on its own key, not on which batch it was drawn in or where."""

from __future__ import annotations

import jax
import jax.numpy as jnp


def row_keys(key, batch: int):
    """The per-row keys (batch,) of a sampling call: `key` itself when it holds one key per row, else
    fold_in(key, b) for row b (one key shared by the batch), or the key itself for a batch of one (which
    draws what earlier versions drew)."""
    if key.shape == (batch,):
        return key
    if batch == 1:
        return key[None]
    return jax.vmap(lambda b: jax.random.fold_in(key, b))(jnp.arange(batch))


def row_key(key, row: int, rows: int):
    """Row `row`'s key of a group of `rows` rows drawn with one key, as `row_keys` makes them."""
    return key if rows == 1 else jax.random.fold_in(key, row)


def draw(keys, p, logits, temperature):
    """Codes (B,) int32 of position p drawn from softmax(logits / temperature), logits (B, n_codes), row b with
    the noise of fold_in(keys[b], p)."""
    code = jax.vmap(lambda k, x: jax.random.categorical(jax.random.fold_in(k, p), x / temperature))(keys, logits)
    return code.astype(jnp.int32)
