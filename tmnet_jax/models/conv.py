"""The TextureVAE's stride-2 convolutions with gradients that XLA's CPU backend computes fast.

A VQ-VAE-2 resamples with 4 x 4 stride-2 convolutions (padding 1) on the way down and 4 x 4 stride-2 transposed
convolutions ("SAME") on the way up. XLA lowers the input gradient of a strided convolution, and the forward pass
and kernel gradient of a transposed one, to input-dilated convolutions, which its CPU backend runs up to 20x slower
than PyTorch on the same CPU. The two operations are each other's adjoint, so each one's backward pass is written
here with the other's fast form (same mathematics, another order of summation):

- `down_conv` (4 x 4, stride 2, padding 1): forward and kernel gradient as XLA's strided convolution; input gradient
  as `up_conv`'s sub-pixel forward pass with the flipped, transposed kernel.
- `up_conv` (4 x 4, stride 2, "SAME", the kernel not flipped: `flax.nnx.ConvTranspose`'s semantics): forward as four
  2 x 2 stride-1 convolutions, one per output phase, interleaved (sub-pixel convolution); input gradient as a strided
  convolution of the output gradient; kernel gradient as that strided convolution's kernel gradient.

`StridedConv` and `UpConv` (and `PointwiseConv`, a 1 x 1 convolution as a matmul) are `nnx.Conv` /
`nnx.ConvTranspose` with these calls: the same parameters, names and
initialisation, so checkpoints and converted reference weights load unchanged. Compile steps that use them with
`conv_compiler_options()` (see `CONV_COMPILER_OPTIONS`).
"""

from __future__ import annotations

from functools import wraps
from typing import Any, Callable, cast

import jax
import jax.numpy as jnp
from flax import nnx

_DIMS = ("NHWC", "HWIO", "NHWC")

# XLA's CPU backend hands convolutions to YNNPACK by default; its kernel gradients with large windows run at a
# quarter of the matmul rate on the development CPU, where XLA's own (Eigen) convolutions run near it. Pass
# `conv_compiler_options()` as `jax.jit(..., compiler_options=...)`: other backends reject CPU options.
CONV_COMPILER_OPTIONS = {"xla_cpu_experimental_ynn_fusion_type": ""}


def conv_compiler_options() -> dict[str, str]:
    """The compiler options for steps with convolutions on this backend: `CONV_COMPILER_OPTIONS` on a CPU, none
    elsewhere."""
    return dict(CONV_COMPILER_OPTIONS) if jax.default_backend() == "cpu" else {}


def conv_jit(fn: Callable, **jit_kwargs) -> Callable:
    """`jax.jit(fn, **jit_kwargs)` compiled with `conv_compiler_options()`, chosen at the first call (when the
    backend is known, not at import): for the TextureVAE's inference programs. `.lower(...)` as jax.jit's."""
    jitted: list[Any] = []

    def get():
        if not jitted:
            jitted.append(jax.jit(fn, compiler_options=conv_compiler_options() or None, **jit_kwargs))
        return jitted[0]

    @wraps(fn)
    def call(*args, **kwargs):
        return get()(*args, **kwargs)

    cast(Any, call).lower = lambda *args, **kwargs: get().lower(*args, **kwargs)
    return call


def _strided(x, w):
    """4 x 4 stride-2 convolution with padding 1: x (N, H, W, Ci), w (4, 4, Ci, Co) -> (N, H/2, W/2, Co)."""
    return jax.lax.conv_general_dilated(x, w, (2, 2), ((1, 1), (1, 1)), dimension_numbers=_DIMS)


def _strided_kernel_grad(x, g):
    """The gradient of sum(g * _strided(x, w)) with respect to w: x (N, H, W, Ci), g (N, H/2, W/2, Co) ->
    (4, 4, Ci, Co)."""
    zero = jnp.zeros((4, 4, x.shape[-1], g.shape[-1]), x.dtype)
    return jax.vjp(lambda w: _strided(x, w), zero)[1](g)[0]


def _adjoint_kernel(w):
    """The kernel (4, 4, Co, Ci) of the adjoint resampling: flipped in space, input and output swapped."""
    return jnp.flip(w, (0, 1)).transpose(0, 1, 3, 2)


# Per output phase a of `_sub_pixel`: the kernel taps it uses and the padding (low, high) of its 2 x 2 convolution.
# With "SAME" padding, y[2m + a] = sum over taps t with a + t even of x[m + (a + t - 2) / 2] w[t].
_PHASES = {0: ((0, 2), (1, 0)), 1: ((1, 3), (0, 1))}


# Below this many output channels (an RGBA decoder's last layer) one matmul for all 16 taps and shifted sums beat
# four convolutions with a handful of outputs each.
_FEW_OUTPUTS = 16


def _sub_pixel(x, w):
    """The transposed convolution (4 x 4, stride 2, "SAME"): x (N, H, W, Ci), w (4, 4, Ci, Co) -> (N, 2H, 2W, Co)."""
    if w.shape[-1] < _FEW_OUTPUTS:
        return _sub_pixel_taps(x, w)
    n, h, wd, _ = x.shape
    rows = []
    for a in (0, 1):
        taps_a, pad_a = _PHASES[a]
        cols = []
        for b in (0, 1):
            taps_b, pad_b = _PHASES[b]
            k = w[jnp.asarray(taps_a)][:, jnp.asarray(taps_b)]
            cols.append(jax.lax.conv_general_dilated(x, k, (1, 1), (pad_a, pad_b), dimension_numbers=_DIMS))
        rows.append(jnp.stack(cols, axis=3))  # (N, H, W, 2 [b], Co)
    return jnp.stack(rows, axis=2).reshape(n, 2 * h, 2 * wd, w.shape[-1])


def _sub_pixel_taps(x, w):
    """`_sub_pixel` as x @ w for every tap at once (N, H + 2, W + 2, 4, 4, Co), then each output phase's sum of its
    four taps' shifted products."""
    n, h, wd, ci = x.shape
    co = w.shape[-1]
    xp = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    y = (xp.reshape(-1, ci) @ w.transpose(2, 0, 1, 3).reshape(ci, 16 * co)).reshape(n, h + 2, wd + 2, 4, 4, co)
    rows = []
    for a in (0, 1):
        cols = []
        for b in (0, 1):
            # tap t of phase a reads x[m + (a + t - 2) / 2], i.e. xp row m + (a + t) / 2
            cols.append(
                sum(
                    y[:, (a + ti) // 2 : (a + ti) // 2 + h, (b + tj) // 2 : (b + tj) // 2 + wd, ti, tj]
                    for ti in _PHASES[a][0]
                    for tj in _PHASES[b][0]
                )
            )
        rows.append(jnp.stack(cols, axis=3))
    return jnp.stack(rows, axis=2).reshape(n, 2 * h, 2 * wd, co)


@jax.custom_vjp
def down_conv(x, w):
    """4 x 4 stride-2 convolution, padding 1: x (N, H, W, Ci), w (4, 4, Ci, Co) -> (N, H/2, W/2, Co) (H, W even)."""
    return _strided(x, w)


def _down_fwd(x, w):
    return _strided(x, w), (x, w)


def _down_bwd(residuals, g):
    x, w = residuals
    return _sub_pixel(g, _adjoint_kernel(w)), _strided_kernel_grad(x, g)


down_conv.defvjp(_down_fwd, _down_bwd)


@jax.custom_vjp
def up_conv(x, w):
    """4 x 4 stride-2 transposed convolution, "SAME", as `nnx.ConvTranspose` (kernel not flipped):
    x (N, H, W, Ci), w (4, 4, Ci, Co) -> (N, 2H, 2W, Co)."""
    return _sub_pixel(x, w)


def _up_fwd(x, w):
    return _sub_pixel(x, w), (x, w)


def _up_bwd(residuals, g):
    x, w = residuals
    # y = up(x, w) is the adjoint of x' = _strided(y', K) with K = _adjoint_kernel(w); so dL/dx = _strided(g, K)
    # and dL/dw is K's kernel gradient for input g and output gradient x, flipped and transposed back.
    return _strided(g, _adjoint_kernel(w)), _adjoint_kernel(_strided_kernel_grad(g, x))


up_conv.defvjp(_up_fwd, _up_bwd)


def add_bias(y, bias):
    """y (..., C) + bias (C,); the bias gradient is a matmul with ones (XLA's CPU reduction over all but the last
    axis is 2-4x slower). Inside `jax.shard_map`, a bias replicated over axes that y varies over is cast to
    varying first, so that its gradient is summed over them as for a plain addition."""
    axes = tuple(jax.typeof(y).manual_axis_type.varying - jax.typeof(bias).manual_axis_type.varying)
    return _add_bias(y, jax.lax.pcast(bias, axes, to="varying") if axes else bias)


@jax.custom_vjp
def _add_bias(y, bias):
    return y + bias


def _add_bias_fwd(y, bias):
    return y + bias, None


def _add_bias_bwd(_, g):
    return g, jnp.ones((g.size // g.shape[-1],), g.dtype) @ g.reshape(-1, g.shape[-1])


_add_bias.defvjp(_add_bias_fwd, _add_bias_bwd)


def _plus_bias(module: nnx.Conv | nnx.ConvTranspose, y):
    """y with the module's bias added (by `add_bias`), if it has one."""
    return add_bias(y, module.bias[...]) if module.bias is not None else y


def _same_conv(x, w):
    """Stride-1 convolution, "same" padding, odd k: x (N, H, W, Ci), w (k, k, Ci, Co) -> (N, H, W, Co)."""
    p = (w.shape[0] - 1) // 2
    return jax.lax.conv_general_dilated(x, w, (1, 1), ((p, p), (p, p)), dimension_numbers=_DIMS)


def _batched(fn, x, *args):
    """fn on x (*batch, H, W, C) with its batch dimensions flattened into one."""
    lead = x.shape[:-3]
    y = fn(x.reshape((-1,) + x.shape[-3:]), *args)
    return y.reshape(lead + y.shape[1:])


class Conv(nnx.Conv):
    """`nnx.Conv(a, b, (k, k), padding=(k - 1) // 2)` (stride 1, odd k), its bias added by `add_bias`."""

    def __init__(self, in_features: int, out_features: int, kernel: int, *, rngs: nnx.Rngs, **kwargs):
        super().__init__(in_features, out_features, (kernel, kernel), padding=(kernel - 1) // 2, rngs=rngs, **kwargs)

    def __call__(self, x):
        return _plus_bias(self, _batched(_same_conv, x, self.kernel[...]))


class PointwiseConv(nnx.Conv):
    """`nnx.Conv(a, b, (1, 1))` computed as a matmul (XLA's CPU convolutions of a 1 x 1 window are slower)."""

    def __init__(self, in_features: int, out_features: int, *, rngs: nnx.Rngs, **kwargs):
        super().__init__(in_features, out_features, (1, 1), rngs=rngs, **kwargs)

    def __call__(self, x):
        return _plus_bias(self, x @ self.kernel[...][0, 0])


class StridedConv(nnx.Conv):
    """`nnx.Conv(a, b, (4, 4), strides=(2, 2), padding=1)` computed with `down_conv`."""

    def __init__(self, in_features: int, out_features: int, *, rngs: nnx.Rngs, **kwargs):
        super().__init__(in_features, out_features, (4, 4), strides=(2, 2), padding=1, rngs=rngs, **kwargs)

    def __call__(self, x):
        if x.shape[-3] % 2 or x.shape[-2] % 2:  # down_conv's adjoint assumes even sizes
            return super().__call__(x)
        return _plus_bias(self, _batched(down_conv, x, self.kernel[...]))


class UpConv(nnx.ConvTranspose):
    """`nnx.ConvTranspose(a, b, (4, 4), strides=(2, 2), padding="SAME")` computed with `up_conv`."""

    def __init__(self, in_features: int, out_features: int, *, rngs: nnx.Rngs, **kwargs):
        super().__init__(in_features, out_features, (4, 4), strides=(2, 2), padding="SAME", rngs=rngs, **kwargs)

    def __call__(self, x):
        return _plus_bias(self, _batched(up_conv, x, self.kernel[...]))
