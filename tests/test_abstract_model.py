"""`abstract_model`: the same module as `nnx.eval_shape` of the builder, and with real arrays the same draws."""

import jax
import numpy as np
from flax import nnx

from tmnet_jax.models.abstract import abstract_model, host_counted_rngs
from tmnet_jax.models.pixelsnail import PixelSNAIL, preset_config
from tmnet_jax.models.texture_vae import TextureVAE, TextureVAEConfig


def _structure(model):
    graphdef, state = nnx.split(model)
    return graphdef, jax.tree.map(lambda x: (x.shape, x.dtype), state)


def test_abstract_model_matches_eval_shape():
    for build in (
        lambda rngs: PixelSNAIL(preset_config("tiny", cond_kind="vector", cond_dim=4), rngs),
        lambda rngs: TextureVAE(TextureVAEConfig(), rngs),
    ):
        fast = abstract_model(build)
        plain = nnx.eval_shape(lambda build=build: build(nnx.Rngs(0)))
        assert _structure(fast) == _structure(plain)
        assert all(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree.leaves(nnx.state(fast)))


def test_host_counted_rngs_draw_the_keys_of_nnx_rngs():
    fast, plain = host_counted_rngs(3), nnx.Rngs(3)
    for _ in range(4):
        np.testing.assert_array_equal(jax.random.key_data(fast()), jax.random.key_data(plain()))
    built = PixelSNAIL(preset_config("tiny"), host_counted_rngs(0))
    reference = PixelSNAIL(preset_config("tiny"), nnx.Rngs(0))
    for a, b in zip(jax.tree.leaves(nnx.state(built, nnx.Param)), jax.tree.leaves(nnx.state(reference, nnx.Param))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_host_counter_reads_are_copies():
    """Flax increments a counter in place; a read handed to an asynchronously dispatched fold_in must not change."""
    stream = host_counted_rngs(0).params
    read = stream.count[...]
    assert not np.shares_memory(read, stream.count.get_value())
    stream()
    stream()
    assert int(read) == 0 and int(stream.count[...]) == 2
