"""Pieces every data-parallel step shares (inside `jax.shard_map` over the `data` axis)."""

from __future__ import annotations

import jax
import optax

from tmnet_jax.train.mesh import DATA_AXIS


def device_mean_gradient(grads):
    """The batch-mean gradient of replicated parameters from per-device mean losses.

    shard_map's autodiff already sums the gradient of a replicated (unvarying)
    parameter over devices; dividing by the device count gives the mean.
    """
    n = jax.lax.psum(1, DATA_AXIS)
    return jax.tree.map(lambda g: g / n, grads)


def optimizer_update(tx: optax.GradientTransformation, params, opt_state, grads):
    """(new params, new optimizer state) after one optax step."""
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), opt_state
