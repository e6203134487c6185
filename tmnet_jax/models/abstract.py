"""Models built abstractly: the module tree with `jax.ShapeDtypeStruct` leaves and no parameter computed,
to be filled from a checkpoint or a weights file.

`abstract_model(build)` is `nnx.eval_shape(lambda: build(rngs))`, with one difference that makes it 3-5x
faster: the random streams' counters are NumPy scalars rather than JAX arrays. Under `eval_shape` every
`rngs()` call writes its counter back, and Flax's write asks the traced value for its `sharding`. On a
tracer that raises an AttributeError whose message JAX builds by walking back through everything traced
so far, so a model with n initialisers costs O(n^2): 0.5 s for a small PixelSNAIL, seconds for a whole run.
A NumPy counter is a plain value: the same keys are drawn (fold_in of the key and the count), and the
model's structure, shapes and dtypes are the same as with `nnx.Rngs(seed)`.

Each read of a counter is a copy (`_HostCount`). Flax increments the counter in place (`count[...] += 1`),
and JAX may keep a NumPy argument's buffer rather than copy it until an asynchronously dispatched
`fold_in` runs: with a shared buffer, a key could be drawn with a later count (seen under load in CI).
"""

from __future__ import annotations

from typing import Callable, TypeVar

import numpy as np
from flax import nnx

M = TypeVar("M", bound=nnx.Module)


class _HostCount(np.ndarray):
    """A NumPy counter whose reads (`count[...]`) are copies, so that nothing handed to JAX changes later."""

    def __getitem__(self, index):
        return np.array(np.asarray(self)[index])


def host_counted_rngs(seed: int = 0) -> nnx.Rngs:
    """`nnx.Rngs(seed)` whose streams count on the host (NumPy uint32 scalars); for abstract builds only."""
    rngs = nnx.Rngs(seed)
    for stream in vars(rngs).values():
        count = getattr(stream, "count", None)
        if isinstance(stream, nnx.RngStream) and isinstance(count, nnx.RngCount):
            counter = np.zeros(np.shape(count.get_value()), np.uint32).view(_HostCount)
            # flax annotates the count as a jax.Array; a NumPy one is the point here (module docstring)
            stream.count = nnx.RngCount(counter, tag=stream.tag)  # type: ignore[arg-type]
    return rngs


def abstract_model(build: Callable[[nnx.Rngs], M], seed: int = 0) -> M:
    """`build(rngs)` under `nnx.eval_shape`: the module with ShapeDtypeStruct leaves (see the module docstring)."""
    return nnx.eval_shape(lambda: build(host_counted_rngs(seed)))
