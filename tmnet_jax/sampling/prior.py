"""Sampling index maps from a PixelSNAIL prior: `sample(model, cond, key, method=...)`.

Two samplers that draw the same maps for the same key (position p's code of row b is
drawn from softmax(logits / temperature) with the Gumbel noise of
`jax.random.fold_in(row_key_b, p)`, the row keys given or fold_in(key, b) of one key
(a batch of one: the key itself), `draws.py`), each one jitted function around a `lax.fori_loop` over the N = H * W
raster positions, batched over samples. A map depends only on its row key, so maps
drawn one by one equal the same maps drawn in one batch with their keys:

- "naive" (`naive.py`): the reference behaviour, the full network on the whole map
  at every position: N forward passes, about N / 2 times the work of one.
- "cached" (`cached.py`, Ramachandran et al. 2017, "Fast Generation for
  Convolutional Autoregressive Models"): every activation at position p depends only
  on codes at positions < p (rows above, and the same row to the left), so each step
  computes every layer at position p only, from caches of earlier positions. The loop
  is nested: a fori_loop over rows around a fori_loop over columns.

  * before the loop: the weight norms of every kernel, the condition MLP or the
    conditioning ResNet on the top map (read at (i // 2, j // 2), the nearest 2x
    upsampling), and the background (computed per position);
  * input layer: a gather of kernel rows from the code buffer (the map with a
    border of -1 = no code), no one-hot;
  * causal 3x3/5x5 convs (two per residual block), split by kernel rows. The k - 1
    rows above the current row are known when the row starts (for deeper layers too:
    their inputs on earlier rows were computed during earlier rows), so once per row
    each conv's rows-above part is computed for all W columns as one matmul from a
    buffer of its input on the k - 1 rows above, (B, W + k - 1, k - 1, C) (transposed,
    weights times buffer, at small batches, where XLA's CPU matmul with few rows is
    slow): the weights are read once per row instead of once per position. Per position only
    the masked last kernel row remains, its left k // 2 columns on a buffer of the
    conv's input on the current row, (B, W + k - 1, C); at the row's end that row is
    shifted into the rows-above buffer;
  * attention: keys and values of all positions (B, n_head, N, dh) per block; each
    step stores p's and attends from p's query to positions < p (the same masking
    and zero output at p = 0 as the full model), reading only the chunks of whole
    rows (about N / 8 positions each) that hold positions < p, with a running softmax;
  * the condition's projection into every residual block is added to the second
    conv's rows-above part once per row (a vector condition: the same each row), so
    no step reads those weights;
  * 1x1 layers (attention's gated blocks, the output) run on the one position.

  Cost: the convolutions do the work of one full forward pass in total (plus
  (W + k - 1) / W on the rows-above matmuls), most of it in per-row matmuls of
  B W rows; attention reads about p + N / 8 cached keys and values at step p. Per
  step at batch 1 the weights read are the per-position ones only: the last kernel
  rows' left halves and the 1x1 layers (rosinality-top: about 40 MB of its 340 MB).
  The caches are updated in place (the loop body copies none of them; `_row_conv`
  orders its write before its read so that XLA can). Speeds, with the fraction of
  the machine's floor: benchmarks/sampling.py, docs/benchmarks.md#sampling.

Classifier-free guidance (`sample(..., uncond=U, guidance=w)`, cached only): each position's
code is drawn from l_c + w (l_c - l_u), the logits under `cond` and under `uncond` computed as one
batch of twice the rows; w = 0 draws what `sample` draws without it.

The samples equal up to float rounding of the logits (an argmax flip needs two
Gumbel-perturbed logits within ~1e-6 of each other).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.sampling.cached import sample_cached, sample_guided_cached, teacher_forced_logits
from tmnet_jax.sampling.naive import sample_naive

METHODS = {"naive": sample_naive, "cached": sample_cached}

__all__ = ["METHODS", "sample", "teacher_forced_logits"]


def _batched_cond(model: PixelSNAIL, cond, batch: int):
    """cond broadcast to the batch (a batched cond sets it; `batch` must be 1 or equal)."""
    c = model.config
    if c.cond_kind == "none" or cond is None:
        model.check_cond(cond)
        return None, batch
    dtype = jnp.float32 if c.cond_is_vector else None
    cond = jnp.asarray(cond, dtype)
    per_sample = 1 if c.cond_is_vector else 2
    if cond.ndim == per_sample:
        cond = jnp.broadcast_to(cond, (batch,) + cond.shape)
    elif cond.ndim == per_sample + 1 and batch not in (1, cond.shape[0]):
        raise ShapeError(f"cond holds {cond.shape[0]} samples but batch={batch}")
    elif cond.ndim == per_sample + 1:
        batch = cond.shape[0]
    model.check_cond(cond)
    return cond, batch


@partial(jax.jit, static_argnums=(0, 5, 6))
def _sample(graphdef, state, cond, key, temperature, method: str, batch: int):
    model = nnx.merge(graphdef, state)
    return METHODS[method](model, cond, key, temperature, batch)


@partial(jax.jit, static_argnums=(0, 7))
def _sample_guided(graphdef, state, cond, uncond, key, temperature, scale, batch: int):
    model = nnx.merge(graphdef, state)
    return sample_guided_cached(model, cond, uncond, key, temperature, scale, batch)


def sample(
    model: PixelSNAIL,
    cond,
    key,
    method: str = "cached",
    temperature: float = 1.0,
    batch: int = 1,
    uncond=None,
    guidance: float = 0.0,
) -> jax.Array:
    """Index maps (batch, H, W) int32 drawn from the prior, dropout off.

    cond: None (unconditioned model), a vector (cond_dim,) or (batch, cond_dim), or a
    top index map (Ht, Wt) or (batch, Ht, Wt); a single condition is shared by the batch.
    key: one key (row b draws with fold_in(key, b); a batch of one with the key itself) or one key per row
    (batch,).
    method: "cached" (fast) or "naive" (reference; same maps for the same key).
    uncond: a vector-conditioned model's condition without the guide (shaped as cond), for classifier-free
    guidance of strength `guidance` >= 0 (the module docstring; cached only).
    """
    if method not in METHODS:
        raise ShapeError(f"unknown sampling method {method!r}; expected one of: {', '.join(METHODS)}")
    if not float(temperature) > 0.0:
        raise ShapeError(f"temperature must be > 0, got {temperature}")
    if int(batch) < 1:
        raise ShapeError(f"batch must be >= 1, got {batch}")
    cond, batch = _batched_cond(model, cond, int(batch))
    if jnp.shape(key) not in ((), (batch,)):
        raise ShapeError(f"key must be one key or one per row ({batch},), got shape {jnp.shape(key)}")
    graphdef, state = nnx.split(model)
    if uncond is not None:
        if method != "cached" or not model.config.cond_is_vector:
            raise ShapeError("classifier-free guidance needs the cached sampler and a vector-conditioned prior")
        if not float(guidance) >= 0.0:
            raise ShapeError(f"guidance must be >= 0, got {guidance}")
        uncond, _ = _batched_cond(model, uncond, batch)
        if uncond.shape != cond.shape:
            raise ShapeError(f"uncond {uncond.shape} must be shaped as cond {cond.shape}")
        return _sample_guided(
            graphdef, state, cond, uncond, key, jnp.float32(temperature), jnp.float32(guidance), batch
        )
    return _sample(graphdef, state, cond, key, jnp.float32(temperature), method, batch)
