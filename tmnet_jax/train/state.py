"""The train state: one pytree of plain arrays, what step functions take and return.

A model is split at the pure boundary into its graph definition (static), its
trainable parameters (`nnx.Param`) and every other variable (`extra`: EMA
codebooks, ...), both as pure nested dicts of arrays so that optax and orbax
see ordinary pytrees. `model_of(graphdef, state)` merges them back.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx


@dataclass
class TrainState:
    """step () int32; params / extra: pure dicts of arrays; opt_state: optax state of params;
    rng: raw key data (uint32, as `jax.random.key_data` gives) for per-step randomness."""

    step: jax.Array
    params: Any
    extra: Any
    opt_state: Any
    rng: jax.Array

    def next_key(self) -> tuple[jax.Array, jax.Array]:
        """(key for this step, rng data to store): a deterministic split of the stored key."""
        key, sub = jax.random.split(jax.random.wrap_key_data(self.rng))
        return sub, jax.random.key_data(key)


jax.tree_util.register_dataclass(TrainState, data_fields=["step", "params", "extra", "opt_state", "rng"], meta_fields=[])


def split_model(model: nnx.Module) -> tuple[nnx.GraphDef, dict, dict]:
    """(graphdef, params, extra) with params / extra as pure dicts of arrays."""
    graphdef, params, extra = nnx.split(model, nnx.Param, ...)
    return graphdef, nnx.to_pure_dict(params), nnx.to_pure_dict(extra)


def model_of(graphdef: nnx.GraphDef, params, extra) -> nnx.Module:
    """The module from its graphdef and pure-dict state."""
    return nnx.merge(graphdef, params, extra)


def create_train_state(model: nnx.Module, tx: optax.GradientTransformation, seed: int) -> tuple[nnx.GraphDef, TrainState]:
    """(graphdef, TrainState at step 0) of a freshly initialised model."""
    graphdef, params, extra = split_model(model)
    rng = jax.random.key_data(jax.random.fold_in(jax.random.key(seed), 1))
    state = TrainState(jnp.zeros((), jnp.int32), params, extra, tx.init(params), rng)
    # distinct buffers for every leaf (initialisers may share one array), so the step can donate them
    return graphdef, jax.tree.map(lambda x: jnp.array(x, copy=True), state)


def abstract_like(tree, sharding) -> Any:
    """ShapeDtypeStructs of a pytree's arrays, laid out by `sharding` (a restore target)."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x), sharding=sharding), tree)
