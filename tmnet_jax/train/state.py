"""The train state: one pytree of plain arrays, what step functions take and return.

A model is split at the pure boundary (`tmnet_jax.models.pure`) into its graph
definition, its parameters and its other variables (`extra`: EMA codebooks,
...); the TrainState adds the optimizer state, the step and the RNG.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import nnx

from tmnet_jax.models.pure import split_model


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

    def model_item(self) -> dict[str, Any]:
        """The checkpoint's `model` item: {"params", "extra"}."""
        return {"params": self.params, "extra": self.extra}

    def train_item(self) -> dict[str, Any]:
        """The checkpoint's `train` item: {"step", "opt_state", "rng"}."""
        return {"step": self.step, "opt_state": self.opt_state, "rng": self.rng}

    @classmethod
    def from_items(cls, model: dict[str, Any], train: dict[str, Any]) -> "TrainState":
        return cls(train["step"], model["params"], model["extra"], train["opt_state"], train["rng"])


jax.tree_util.register_dataclass(
    TrainState, data_fields=["step", "params", "extra", "opt_state", "rng"], meta_fields=[]
)


def create_train_state(
    model: nnx.Module, tx: optax.GradientTransformation, seed: int
) -> tuple[nnx.GraphDef, TrainState]:
    """(graphdef, TrainState at step 0) of a freshly initialised model."""
    graphdef, params, extra = split_model(model)
    rng = jax.random.key_data(jax.random.fold_in(jax.random.key(seed), 1))
    state = TrainState(jnp.zeros((), jnp.int32), params, extra, tx.init(params), rng)
    # distinct buffers for every leaf (initialisers may share one array), so the step can donate them
    return graphdef, jax.tree.map(lambda x: jnp.array(x, copy=True), state)
