"""The data-parallel step builder and the pieces every step shares (inside `jax.shard_map` over `data`)."""

from __future__ import annotations

from typing import Callable

import jax
import optax
from jax.sharding import PartitionSpec as P

from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState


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


def finish_step(tx: optax.GradientTransformation, state, grads, losses: dict, rng):
    """The end of a VAE-style data-parallel step: mean gradient over devices, losses pmean'd, one optax
    update -> (next TrainState with `rng`, metrics = losses + grad_norm). `state` is the TrainState the
    gradients were taken at (its `extra` is kept)."""
    grads = device_mean_gradient(grads)
    losses = jax.lax.pmean(losses, DATA_AXIS)
    params, opt_state = optimizer_update(tx, state.params, state.opt_state, grads)
    return TrainState(state.step + 1, params, state.extra, opt_state, rng), dict(
        losses, grad_norm=optax.tree.norm(grads)
    )


def data_parallel_step(
    per_device: Callable, mesh, batch_keys: tuple[str, ...], compiler_options: dict | None = None
) -> Callable:
    """The compiled step (TrainState, global batch dict) -> (TrainState, metrics).

    per_device(state, *arrays) runs on each device's share of the batch (the arrays of `batch_keys`, split on
    their first axis over the mesh's data axis) and returns the replicated (next state, metrics); the state
    is replicated and donated. `compiler_options` go to XLA (e.g. `models.conv.conv_compiler_options()`)."""
    sharded = jax.shard_map(
        per_device, mesh=mesh, in_specs=(P(),) + (P(DATA_AXIS),) * len(batch_keys), out_specs=(P(), P())
    )
    return jax.jit(
        lambda state, batch: sharded(state, *(batch[k] for k in batch_keys)),
        donate_argnums=0,
        compiler_options=compiler_options or None,
    )
