"""The pure boundary of a Flax NNX module: graph definition + pure dicts of arrays.

A model is split into its graph definition (static), its trainable parameters
(`nnx.Param`) and every other variable (`extra`: EMA codebooks, statistics,
...), both as pure nested dicts of arrays so that optax, orbax and jitted
functions see ordinary pytrees; `model_of` merges them back.
"""

from __future__ import annotations

from typing import Any, TypeVar

import jax
import jax.numpy as jnp
from flax import nnx

M = TypeVar("M", bound=nnx.Module)


def split_model(model: M) -> tuple[nnx.GraphDef[M], dict, dict]:
    """(graphdef, params, extra) with params / extra as pure dicts of arrays."""
    graphdef, params, *others = nnx.split(model, nnx.Param, ...)
    (extra,) = others
    return graphdef, nnx.to_pure_dict(params), nnx.to_pure_dict(extra)


def model_of(graphdef: nnx.GraphDef[M], params, extra) -> M:
    """The module from its graphdef and pure-dict state."""
    return nnx.merge(graphdef, params, extra)


def abstract_like(tree, sharding) -> Any:
    """ShapeDtypeStructs of a pytree's arrays, laid out by `sharding` (a restore target)."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x), sharding=sharding), tree)
