"""Sampling index maps from a PixelSNAIL prior: `sample(model, cond, key, method=...)`.

Two samplers that draw the same maps for the same key (position p's code is drawn
from softmax(logits / temperature) with the Gumbel noise of
`jax.random.fold_in(key, p)`), each one jitted function around a `lax.fori_loop`
over the N = H * W raster positions, batched over samples:

- "naive" (`naive.py`): the reference behaviour, the full network on the whole map
  at every position: N forward passes, about N / 2 times the work of one.
- "cached" (`cached.py`, Ramachandran et al. 2017, "Fast Generation for
  Convolutional Autoregressive Models"): every activation at position p depends only
  on codes at positions < p (rows above, and the same row to the left), so each step
  computes every layer at position p only, from caches of earlier positions:

  * before the loop: the weight norms of every kernel, the condition MLP or the
    conditioning ResNet on the top map (read at (i // 2, j // 2), the nearest 2x
    upsampling), and the background (computed per position);
  * input layer: a gather of kernel rows from the code buffer (the map with a
    border of -1 = no code), no one-hot;
  * causal 3x3/5x5 convs (two per residual block): a ring buffer of the last k rows
    of the conv's input, (B, k, W + k - 1, C); each step writes the input at p and
    contracts the k x k window around it with the (masked) kernel;
  * attention: keys and values of all positions (B, N, channel / 2) per block; each
    step stores p's and attends from p's query to positions < p (the same masking
    and zero output at p = 0 as the full model);
  * 1x1 layers (attention's gated blocks, the output) run on the one position.

  Cost: the convolutions do the work of one full forward pass in total, spread over
  N steps; attention reads all N cached keys and values each step (masked, so fixed
  shapes), 2x the triangular minimum: O(N^2 C) in all, like one full pass. Memory
  per sample: k (W + k - 1) (channel + res_channel) floats per residual block, N
  channel floats per attention block (tmnet-top: about 2.4 MB of rings and 6.3 MB of
  keys and values). At batch 1 a step is bound by reading the weights; the step
  shapes do not depend on p.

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
from tmnet_jax.sampling.cached import sample_cached, teacher_forced_logits
from tmnet_jax.sampling.naive import sample_naive

METHODS = {"naive": sample_naive, "cached": sample_cached}

__all__ = ["METHODS", "sample", "teacher_forced_logits"]


def _batched_cond(model: PixelSNAIL, cond, batch: int):
    """cond broadcast to the batch (a batched cond sets it; `batch` must be 1 or equal)."""
    c = model.config
    if c.cond_kind == "none" or cond is None:
        model.check_cond(cond)
        return None, batch
    dtype = jnp.float32 if c.cond_kind == "vector" else None
    cond = jnp.asarray(cond, dtype)
    per_sample = 1 if c.cond_kind == "vector" else 2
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


def sample(model: PixelSNAIL, cond, key, method: str = "cached", temperature: float = 1.0, batch: int = 1) -> jax.Array:
    """Index maps (batch, H, W) int32 drawn from the prior, dropout off.

    cond: None (unconditioned model), a vector (cond_dim,) or (batch, cond_dim), or a
    top index map (Ht, Wt) or (batch, Ht, Wt); a single condition is shared by the batch.
    method: "cached" (fast) or "naive" (reference; same maps for the same key).
    """
    if method not in METHODS:
        raise ShapeError(f"unknown sampling method {method!r}; expected one of: {', '.join(METHODS)}")
    if not float(temperature) > 0.0:
        raise ShapeError(f"temperature must be > 0, got {temperature}")
    if int(batch) < 1:
        raise ShapeError(f"batch must be >= 1, got {batch}")
    cond, batch = _batched_cond(model, cond, int(batch))
    graphdef, state = nnx.split(model)
    return _sample(graphdef, state, cond, key, jnp.float32(temperature), method, batch)
