"""The TextureVAE's fast convolutions equal flax's plain ones: outputs, input gradients and kernel gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.models.conv import Conv, PointwiseConv, StridedConv, UpConv, conv_compiler_options, conv_jit

PAIRS = {
    "strided": (
        lambda a, b: StridedConv(a, b, rngs=nnx.Rngs(3)),
        lambda a, b: nnx.Conv(a, b, (4, 4), strides=(2, 2), padding=1, rngs=nnx.Rngs(3)),
    ),
    "up": (
        lambda a, b: UpConv(a, b, rngs=nnx.Rngs(3)),
        lambda a, b: nnx.ConvTranspose(a, b, (4, 4), strides=(2, 2), padding="SAME", rngs=nnx.Rngs(3)),
    ),
    "3x3": (
        lambda a, b: Conv(a, b, 3, rngs=nnx.Rngs(3)),
        lambda a, b: nnx.Conv(a, b, (3, 3), padding=1, rngs=nnx.Rngs(3)),
    ),
    "pointwise": (
        lambda a, b: PointwiseConv(a, b, rngs=nnx.Rngs(3)),
        lambda a, b: nnx.Conv(a, b, (1, 1), rngs=nnx.Rngs(3)),
    ),
}


def _value_and_grads(module, x, cotangent, compiler_options=None):
    graphdef, params = nnx.split(module)

    def loss(params, x):
        return jnp.sum(cotangent * nnx.merge(graphdef, params)(x))

    fn = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)), compiler_options=compiler_options)
    out = jax.jit(lambda p, x: nnx.merge(graphdef, p)(x))(params, x)
    return out, fn(params, x)[1]


def _close(a, b, what):
    scale = float(jnp.max(jnp.abs(b))) + 1e-12
    err = float(jnp.max(jnp.abs(a - b))) / scale
    assert err < 1e-5, f"{what}: relative error {err:.2e}"


@pytest.mark.parametrize("kind", list(PAIRS))
@pytest.mark.parametrize("channels", [(5, 7), (6, 3), (4, 24)])  # 3 outputs: the taps form of the transposed conv
@pytest.mark.parametrize("shape", [(2, 8, 6), (1, 3, 4, 10)])  # extra batch dims, non-square
def test_same_outputs_and_gradients_as_flax(kind, channels, shape):
    fast, plain = (make(*channels) for make in PAIRS[kind])
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=shape + (channels[0],)).astype(np.float32))
    # the same parameters, under the same names
    fast_params, plain_params = nnx.state(fast, nnx.Param), nnx.state(plain, nnx.Param)
    assert jax.tree.structure(fast_params) == jax.tree.structure(plain_params)
    for a, b in zip(jax.tree.leaves(fast_params), jax.tree.leaves(plain_params)):
        np.testing.assert_array_equal(a, b)
    nnx.update(fast, jax.tree.map(lambda p: p + 0.1 * rng.normal(size=p.shape).astype(np.float32), fast_params))
    nnx.update(plain, nnx.state(fast, nnx.Param))  # a non-zero bias too
    expected = plain(x)
    cotangent = jnp.asarray(rng.normal(size=expected.shape).astype(np.float32))
    out, (grad_params, grad_x) = _value_and_grads(fast, x, cotangent, conv_compiler_options())
    ref_out, (ref_params, ref_x) = _value_and_grads(plain, x, cotangent)
    assert out.shape == ref_out.shape
    _close(out, ref_out, "output")
    _close(grad_x, ref_x, "input gradient")
    for (path, g), ref in zip(jax.tree.leaves_with_path(grad_params), jax.tree.leaves(ref_params)):
        _close(g, ref, f"gradient of {jax.tree_util.keystr(path)}")


def test_strided_conv_odd_sizes_fall_back_to_the_plain_convolution():
    fast, plain = (make(3, 4) for make in PAIRS["strided"])
    x = jnp.asarray(np.random.default_rng(1).normal(size=(2, 7, 5, 3)).astype(np.float32))
    cotangent = jnp.ones(plain(x).shape)
    out, (grads, grad_x) = _value_and_grads(fast, x, cotangent)
    ref_out, (ref_grads, ref_x) = _value_and_grads(plain, x, cotangent)
    _close(out, ref_out, "output")
    _close(grad_x, ref_x, "input gradient")
    _close(grads["kernel"][...], ref_grads["kernel"][...], "kernel gradient")


def test_conv_jit_compiles_with_the_conv_options():
    """A conv_jit function computes what jax.jit's does, static arguments included, and on a CPU is compiled
    with conv_compiler_options(): XLA's own convolutions, not YNNPACK's."""
    graphdef, state = nnx.split(Conv(32, 32, 3, rngs=nnx.Rngs(0)))  # YNNPACK takes convolutions this wide

    def apply(graphdef, state, x):
        return nnx.merge(graphdef, state)(x)

    x = jnp.asarray(np.random.default_rng(2).normal(size=(2, 16, 16, 32)).astype(np.float32))
    fast, plain = conv_jit(apply, static_argnums=0), jax.jit(apply, static_argnums=0)
    np.testing.assert_allclose(np.asarray(fast(graphdef, state, x)), np.asarray(plain(graphdef, state, x)), atol=1e-5)
    if jax.default_backend() == "cpu":
        assert "__ynn_fusion" in plain.lower(graphdef, state, x).compile().as_text()
        assert "__ynn_fusion" not in fast.lower(graphdef, state, x).compile().as_text()
