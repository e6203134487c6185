"""Conditional PixelSNAIL: the autoregressive prior over VQ index maps (docs/models.md#pixelsnail-priors).

The structure is rosinality's PyTorch port (vq-vae-2-pytorch `pixelsnail.py`,
which TM-NET uses): weight-normalised convolutions, an input layer of two
shifted causal convolutions, PixelBlocks of gated residual blocks with causal
convolutions, causal multi-head attention fed by the block input, its output
and a two-channel positional background, and ELU + 1x1 conv to the logits.

Conditioning (`PixelSNAILConfig.cond_kind`):
- "vector" (TM-NET's top prior): cond (B, cond_dim) -> fully connected ReLU
  layers `cond_hidden` (256 -> 128 -> 64 in the reference) -> broadcast over
  positions;
- "top_map" (the bottom prior): the top index map (B, Ht, Wt) -> one-hot ->
  conditioning ResNet (3x3 conv + gated blocks) -> nearest 2x upsampling;
- "quantized_vector" (the authors' top prior, `python/networks/networks_pixelsnail.py`
  `PixelSNAILTop`): cond (B, cond_dim) -> fully connected ReLU layers (BatchNorm after
  all but the last with `cond_batchnorm`; none when `cond_hidden` is empty) -> split
  into tokens of `cond_sub_dim` values -> each token replaced by the index of its
  nearest code in a `cond_codes` x `cond_sub_dim` codebook -> the row of tokens tiled
  over the (H/2, W/2) grid -> one-hot -> conditioning ResNet -> 2x upsampling;
- "none".
The conditioning features reach every causal residual block of every PixelBlock
through a 1x1 projection (no bias) added to its second convolution before the
GLU, as in the reference.

Causality: the logits at (i, j) depend only on codes at earlier raster
positions. The input layer sees rows above (`horizontal`, a "down" conv shifted
down one row) and the same row to the left (`vertical`, a "downright" conv
shifted right one column); the residual convolutions see rows above and the
same row strictly left (the last kernel row is zero from the centre on);
attention sees strictly earlier positions; everything else is per position.
`tmnet_jax.sampling` relies on exactly this to sample one position per step.

Shapes: codes (B, H, W) int -> logits (B, H, W, n_codes); NHWC inside.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.dropout import Dropout

COND_KINDS = ("none", "vector", "top_map", "quantized_vector")
DTYPES = ("float32", "bfloat16", "float16")


@dataclass(frozen=True)
class PixelSNAILConfig:
    """Sizes of a PixelSNAIL prior (the defaults: TM-NET's top prior).

    height, width: the index map; n_codes: codebook size (also of the top map).
    channel: width of the main stream; kernel_size: causal kernel (odd, >= 3).
    n_block PixelBlocks of n_res_block gated residual blocks (hidden res_channel).
    attention: causal attention in every PixelBlock, n_head heads over channel // 2.
    dropout: in every residual block and on the attention weights (training only).
    n_out_res_block: 1x1 gated blocks before the output layer.
    cond_kind: "none" | "vector" | "top_map" | "quantized_vector" (the module docstring).
    cond_dim, cond_hidden: vector condition size and its fully connected layers
        (the last entry is the feature size the residual blocks see, or for
        "quantized_vector" the size that is cut into tokens).
    cond_batchnorm: BatchNorm (running statistics) after every fully connected
        layer but the last ("quantized_vector" only, as the authors' code).
    cond_sub_dim, cond_codes: token size and codebook size of "quantized_vector".
    top_height, top_width: the top map of a "top_map" model (half the grid);
    n_cond_res_block, cond_res_channel, cond_res_kernel: the conditioning ResNet of
        "top_map" and "quantized_vector".
    torch_inplace_elu: reproduce a side effect of the PyTorch code, whose
        in-place ELU overwrites a residual block's input: the block returns
        elu(x) + gate instead of x + gate, and attention keys see elu(block
        input). Only for running weights converted from PyTorch.
    dtype: the compute dtype of the main stream and the conditioning ResNet ("float32",
        "bfloat16" for accelerators); the attention softmax, the vector condition's MLP and
        codebook and the logits stay float32. param_dtype: the parameters' dtype (keep
        "float32" for training: bfloat16 parameters lose small updates).
    """

    height: int = 96
    width: int = 16
    n_codes: int = 256
    channel: int = 256
    kernel_size: int = 5
    n_block: int = 4
    n_res_block: int = 4
    res_channel: int = 128
    attention: bool = True
    n_head: int = 8
    dropout: float = 0.1
    n_out_res_block: int = 0
    cond_kind: str = "vector"
    cond_dim: int = 64
    cond_hidden: tuple[int, ...] = (256, 128, 64)
    top_height: int = 0
    top_width: int = 0
    n_cond_res_block: int = 0
    cond_res_channel: int = 0
    cond_res_kernel: int = 3
    cond_batchnorm: bool = False
    cond_sub_dim: int = 16
    cond_codes: int = 256
    torch_inplace_elu: bool = False
    dtype: str = "float32"
    param_dtype: str = "float32"

    def __post_init__(self):
        def bad(msg):
            raise ValueError(f"PixelSNAILConfig: {msg}")

        for name in ("dtype", "param_dtype"):
            if getattr(self, name) not in DTYPES:
                bad(f"{name} must be one of {', '.join(DTYPES)}, got {getattr(self, name)!r}")

        if self.kernel_size < 3 or self.kernel_size % 2 == 0:
            bad(f"kernel_size must be odd and >= 3 (a 1-wide kernel sees the current position), got {self.kernel_size}")
        for name in ("height", "width", "n_codes", "channel", "res_channel", "n_block"):
            if getattr(self, name) < 1:
                bad(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 <= self.dropout < 1.0:
            bad(f"dropout must be in [0, 1), got {self.dropout}")
        if self.attention and (self.channel // 2 < 1 or (self.channel // 2) % self.n_head):
            bad(
                f"attention width channel // 2 = {self.channel // 2} must be a positive multiple of n_head = "
                f"{self.n_head}"
            )
        if self.cond_kind not in COND_KINDS:
            bad(f"cond_kind must be one of {', '.join(COND_KINDS)}, got {self.cond_kind!r}")
        if self.cond_kind == "vector" and (self.cond_dim < 1 or not self.cond_hidden or min(self.cond_hidden) < 1):
            bad(
                f"a vector condition needs cond_dim >= 1 and non-empty cond_hidden, got {self.cond_dim}, "
                f"{self.cond_hidden}"
            )
        if self.cond_kind == "quantized_vector":
            out = self.cond_hidden[-1] if self.cond_hidden else self.cond_dim
            if self.cond_dim < 1 or self.cond_sub_dim < 1 or out % self.cond_sub_dim:
                bad(f"a quantized_vector condition of {out} values cannot be cut into tokens of {self.cond_sub_dim}")
            tokens = out // self.cond_sub_dim
            if self.height % 2 or self.width % (2 * tokens):
                bad(f"the grid {self.height}x{self.width} must tile the condition's {tokens} tokens on its half grid")
            if self.cond_res_channel < 1 or self.cond_res_kernel % 2 == 0 or self.cond_codes < 1:
                bad("a quantized_vector condition needs cond_codes >= 1, cond_res_channel >= 1, an odd cond_res_kernel")
        if self.cond_kind == "top_map":
            if (2 * self.top_height, 2 * self.top_width) != (self.height, self.width):
                top, grid = f"{self.top_height}x{self.top_width}", f"{self.height}x{self.width}"
                bad(f"the top map must be half the grid: top {top}, grid {grid}")
            if self.cond_res_channel < 1 or self.cond_res_kernel % 2 == 0:
                bad("a top_map condition needs cond_res_channel >= 1 and an odd cond_res_kernel")

    @property
    def cond_channels(self) -> int:
        """Channels of the conditioning features the residual blocks see (0 = none)."""
        if self.cond_kind == "vector":
            return self.cond_hidden[-1]
        return self.cond_res_channel if self.cond_on_half_grid else 0

    @property
    def cond_is_vector(self) -> bool:
        """The condition is a vector (B, cond_dim) ("vector", "quantized_vector")."""
        return self.cond_kind in ("vector", "quantized_vector")

    @property
    def cond_on_half_grid(self) -> bool:
        """The conditioning features are a map on the half grid, upsampled 2x ("top_map", "quantized_vector")."""
        return self.cond_kind in ("top_map", "quantized_vector")


PRESETS: dict[str, PixelSNAILConfig] = {
    "tiny": PixelSNAILConfig(
        height=8,
        width=4,
        n_codes=16,
        channel=16,
        kernel_size=3,
        n_block=1,
        n_res_block=1,
        res_channel=16,
        attention=True,
        n_head=2,
        dropout=0.1,
        cond_kind="vector",
        cond_dim=8,
        cond_hidden=(16, 16, 8),
    ),
    # TM-NET's priors over the six stacked patch maps (docs/models.md#pixelsnail-priors); the defaults are the top one.
    "tmnet-top": PixelSNAILConfig(),
    "tmnet-bottom": PixelSNAILConfig(
        height=192,
        width=32,
        n_codes=256,
        channel=256,
        kernel_size=5,
        n_block=4,
        n_res_block=4,
        res_channel=256,
        attention=False,
        n_head=8,
        dropout=0.1,
        cond_kind="top_map",
        cond_dim=0,
        cond_hidden=(),
        top_height=96,
        top_width=16,
        n_cond_res_block=3,
        cond_res_channel=256,
    ),
    # rosinality's defaults for VQ-VAE-2 on 256 x 256 images.
    "rosinality-top": PixelSNAILConfig(
        height=32,
        width=32,
        n_codes=512,
        channel=256,
        kernel_size=5,
        n_block=4,
        n_res_block=4,
        res_channel=256,
        attention=True,
        n_head=8,
        dropout=0.1,
        cond_kind="none",
        cond_dim=0,
        cond_hidden=(),
    ),
    "rosinality-bottom": PixelSNAILConfig(
        height=64,
        width=64,
        n_codes=512,
        channel=256,
        kernel_size=5,
        n_block=4,
        n_res_block=4,
        res_channel=256,
        attention=False,
        n_head=8,
        dropout=0.1,
        cond_kind="top_map",
        cond_dim=0,
        cond_hidden=(),
        top_height=32,
        top_width=32,
        n_cond_res_block=3,
        cond_res_channel=256,
    ),
}
# The authors' priors (IGLICT/TM-NET python/yaml: six stacked patch maps of 16 / 32), for their weights: the seed
# part's top prior quantises its 64-value geometry code directly, the other parts' priors first run their geometry
# + VGG condition (64 + 6000) through three fully connected layers with BatchNorm; the bottom has no dropout.
PRESETS["tmnet-pytorch-top-seed"] = dataclasses.replace(
    PRESETS["tmnet-top"],
    cond_kind="quantized_vector",
    cond_hidden=(),
    n_cond_res_block=3,
    cond_res_channel=256,
    torch_inplace_elu=True,
)
PRESETS["tmnet-pytorch-top-others"] = dataclasses.replace(
    PRESETS["tmnet-pytorch-top-seed"], cond_dim=6064, cond_hidden=(256, 128, 64), cond_batchnorm=True
)
PRESETS["tmnet-pytorch-bottom"] = dataclasses.replace(PRESETS["tmnet-bottom"], dropout=0.0, torch_inplace_elu=True)


def preset_config(name: str, **overrides) -> PixelSNAILConfig:
    """The config of a preset with some fields replaced; ValueError for unknown names or fields."""
    if name not in PRESETS:
        raise ValueError(f"unknown PixelSNAIL preset {name!r}; expected one of: {', '.join(PRESETS)}")
    known = {f.name for f in dataclasses.fields(PixelSNAILConfig)}
    unknown = sorted(set(overrides) - known)
    if unknown:
        raise ValueError(f"unknown PixelSNAILConfig field(s) {', '.join(unknown)}; fields: {', '.join(sorted(known))}")
    return dataclasses.replace(PRESETS[name], **overrides)


def from_preset(name: str, seed: int = 0, **overrides) -> PixelSNAIL:
    """A randomly initialised PixelSNAIL of a preset (a key of `PRESETS`: "tiny", "tmnet-top", "tmnet-bottom",
    "rosinality-top", "rosinality-bottom", "tmnet-pytorch-top-seed", "tmnet-pytorch-top-others",
    "tmnet-pytorch-bottom"); overrides replace config fields."""
    return PixelSNAIL(preset_config(name, **overrides), nnx.Rngs(seed))


def param_count(model: nnx.Module) -> int:
    """Number of trainable parameters (works on nnx.eval_shape'd models too)."""
    return sum(math.prod(x.shape) for x in jax.tree.leaves(nnx.state(model, nnx.Param)))


def _uniform(key, shape: tuple[int, ...], bound: float):
    """U(-bound, bound) of `shape`, drawn as a flat power-of-two vector and cut: one compiled
    random kernel serves many shapes (eagerly, each new shape costs ~0.3 s of compilation on CPU)."""
    n = math.prod(shape)
    size = 1 << max(n - 1, 1).bit_length()
    return jax.random.uniform(key, (size,), minval=-bound, maxval=bound)[:n].reshape(shape)


def _he_uniform(key, shape, dtype=jnp.float32):
    """He init (uniform, fan_in = shape[0]) for the condition MLP's plain ReLU layers."""
    return _uniform(key, tuple(shape), math.sqrt(6.0 / shape[0])).astype(dtype)


class WNConv(nnx.Module):
    """Weight-normalised conv (kh, kw, in, out): w = g v / |v|, the norm per output channel.

    causal > 0 zeroes the last kernel row from column `causal` on (rosinality's
    'causal' padding), so with the reference padding the output at (i, j) does not
    see the input at (i, j) or to its right. 1x1 convs (and weight-normalised
    linear layers) are applied per position with `point`.
    """

    def __init__(
        self, in_ch: int, out_ch: int, kernel: tuple[int, int], rngs: nnx.Rngs, bias: bool = True, causal: int = 0
    ):
        kh, kw = kernel
        self.causal = causal
        # PyTorch's default init, U(+-1/sqrt(fan_in)) for kernel and bias, which the reference
        # trains from: with weight norm the initial weight is exactly v, and the gated residual
        # branches start small, so the deep stack starts close to the identity.
        bound = 1.0 / math.sqrt(kh * kw * in_ch)
        v = _uniform(rngs.params(), (kh, kw, in_ch, out_ch), bound) * self._mask(kh, kw)
        self.v = nnx.Param(v)
        self.g = nnx.Param(jnp.sqrt(jnp.sum(v**2, axis=(0, 1, 2))))
        self.b = nnx.Param(_uniform(rngs.params(), (out_ch,), bound)) if bias else None

    def _mask(self, kh: int, kw: int):
        mask = jnp.ones((kh, kw, 1, 1))
        return mask.at[-1, self.causal :].set(0.0) if self.causal else mask

    def kernel(self):
        """The normalised kernel (kh, kw, in, out), float32 (the norm of bfloat16 parameters too)."""
        v = self.v[...].astype(jnp.float32)
        v = v * self._mask(v.shape[0], v.shape[1])
        return self.g[...].astype(jnp.float32) * v / jnp.sqrt(jnp.sum(v**2, axis=(0, 1, 2)))

    def bias(self):
        return None if self.b is None else self.b[...]

    def __call__(self, x, padding):
        """x (B, H, W, in), padding ((top, bottom), (left, right)) -> (B, H', W', out), in x's dtype."""
        kernel = self.kernel().astype(x.dtype)
        y = jax.lax.conv_general_dilated(x, kernel, (1, 1), padding, dimension_numbers=("NHWC", "HWIO", "NHWC"))
        return y if self.b is None else y + self.b[...].astype(x.dtype)

    def point(self, x):
        """A 1x1 conv on (..., in) -> (..., out), in x's dtype."""
        y = x @ self.kernel()[0, 0].astype(x.dtype)
        return y if self.b is None else y + self.b[...].astype(x.dtype)


class GatedResBlock(nnx.Module):
    """x + GLU(conv2(dropout(elu(conv1(elu(x)) [+ aux_conv(elu(aux))]))) [+ cond_conv(cond)]).

    kernel 1: per position; causal: rosinality's 'causal' convs (rows above and the
    same row strictly left); otherwise same-padded (the conditioning ResNet).
    """

    def __init__(
        self,
        in_ch: int,
        ch: int,
        kernel: int,
        *,
        causal: bool,
        dropout: float,
        rngs: nnx.Rngs,
        aux_ch: int = 0,
        cond_ch: int = 0,
        inplace_elu: bool = False,
    ):
        self.kernel_size = kernel
        self.is_causal = causal and kernel > 1
        mask = kernel // 2 if self.is_causal else 0
        self.inplace_elu = inplace_elu
        self.conv1 = WNConv(in_ch, ch, (kernel, kernel), rngs, causal=mask)
        self.aux_conv = WNConv(aux_ch, ch, (1, 1), rngs) if aux_ch else None
        self.conv2 = WNConv(ch, 2 * in_ch, (kernel, kernel), rngs, causal=mask)
        self.cond_conv = WNConv(cond_ch, 2 * in_ch, (1, 1), rngs, bias=False) if cond_ch else None
        self.dropout = Dropout(dropout)

    def padding(self):
        k = self.kernel_size
        return ((k - 1, 0), (k // 2, k // 2)) if self.is_causal else ((k // 2, k // 2), (k // 2, k // 2))

    def _conv(self, conv: WNConv, x):
        return conv.point(x) if self.kernel_size == 1 else conv(x, self.padding())

    def __call__(self, x, aux=None, cond=None, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """x (B, H, W, in); aux (B, H, W, aux_ch); cond (B, H, W, cond_ch) or (B, 1, 1, cond_ch)."""
        e = jax.nn.elu(x)
        h = self._conv(self.conv1, e)
        if aux is not None:
            assert self.aux_conv is not None  # built with aux_ch
            h = h + self.aux_conv.point(jax.nn.elu(aux))
        h = self.dropout(jax.nn.elu(h), deterministic=deterministic, rngs=rngs)
        h = self._conv(self.conv2, h)
        if cond is not None:
            assert self.cond_conv is not None  # built with cond_ch
            h = h + self.cond_conv.point(cond)
        return glu_residual(e if self.inplace_elu else x, h)


def glu_residual(x, h):
    """x + a * sigmoid(b) with (a, b) the halves of h's last axis."""
    a, b = jnp.split(h, 2, axis=-1)
    return x + a * jax.nn.sigmoid(b)


def background(height: int, width: int):
    """The positional input (H, W, 2): ((i - H/2) / H, (j - W/2) / W)."""
    i, j = background_at(jnp.arange(height)[:, None], jnp.arange(width)[None, :], height, width)
    return jnp.stack(jnp.broadcast_arrays(i, j), -1)


def background_at(i, j, height: int, width: int):
    """The two background channels at rows i and columns j (arrays of any shape)."""
    return (jnp.asarray(i, jnp.float32) - height / 2) / height, (jnp.asarray(j, jnp.float32) - width / 2) / width


def causal_attention_mask(n: int):
    """(n, n) bool: query q may attend to key k iff k < q (position 0 attends to nothing)."""
    return jnp.arange(n)[None, :] < jnp.arange(n)[:, None]


class CausalAttention(nnx.Module):
    """Multi-head attention over raster positions, each query seeing strictly earlier keys.

    As the reference: masked scores are -1e9 before the softmax and position 0 (no
    earlier key) gets a zero output.
    """

    def __init__(self, query_ch: int, key_ch: int, channel: int, n_head: int, dropout: float, rngs: nnx.Rngs):
        self.query = WNConv(query_ch, channel, (1, 1), rngs)
        self.key = WNConv(key_ch, channel, (1, 1), rngs)
        self.value = WNConv(key_ch, channel, (1, 1), rngs)
        self.n_head = n_head
        self.dropout = Dropout(dropout)

    def __call__(self, query, key, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """query (B, H, W, Cq), key (B, H, W, Ck) -> (B, H, W, channel)."""
        b, h, w, _ = key.shape
        n = h * w

        def heads(x):
            return x.reshape(b, n, self.n_head, -1)

        q = heads(self.query.point(query))
        k = heads(self.key.point(key))
        v = heads(self.value.point(key))
        scores = jnp.einsum("bqhd,bkhd->bhqk", q, k).astype(jnp.float32) / math.sqrt(q.shape[-1])
        mask = causal_attention_mask(n)
        attn = jax.nn.softmax(jnp.where(mask, scores, -1e9), axis=-1) * (jnp.arange(n) > 0)[:, None]
        attn = self.dropout(attn, deterministic=deterministic, rngs=rngs).astype(v.dtype)
        return jnp.einsum("bhqk,bkhd->bqhd", attn, v).reshape(b, h, w, -1)


class PixelBlock(nnx.Module):
    """Causal residual blocks, then attention (keys from [input, out, background], queries
    from [out, background], its output as the aux input of a 1x1 gated block) or, without
    attention, a 1x1 conv of [out, background]."""

    def __init__(self, c: PixelSNAILConfig, rngs: nnx.Rngs):
        ch = c.channel
        self.res = nnx.List(
            [
                GatedResBlock(
                    ch,
                    c.res_channel,
                    c.kernel_size,
                    causal=True,
                    dropout=c.dropout,
                    rngs=rngs,
                    cond_ch=c.cond_channels,
                    inplace_elu=c.torch_inplace_elu,
                )
                for _ in range(c.n_res_block)
            ]
        )
        self.attention = c.attention
        # The in-place ELU of the first residual block overwrites this block's input.
        self.elu_key_input = c.torch_inplace_elu and c.n_res_block > 0
        if c.attention:
            kw: dict[str, Any] = dict(causal=False, dropout=c.dropout, rngs=rngs, inplace_elu=c.torch_inplace_elu)
            self.key_res = GatedResBlock(2 * ch + 2, ch, 1, **kw)
            self.query_res = GatedResBlock(ch + 2, ch, 1, **kw)
            self.attn = CausalAttention(ch + 2, 2 * ch + 2, ch // 2, c.n_head, c.dropout, rngs)
            self.out_res = GatedResBlock(ch, ch, 1, aux_ch=ch // 2, **kw)
        else:
            self.out = WNConv(ch + 2, ch, (1, 1), rngs)

    def __call__(self, x, bg, cond=None, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """x (B, H, W, channel), bg (B, H, W, 2), cond features or None -> (B, H, W, channel)."""
        out = x
        for block in self.res:
            out = block(out, cond=cond, deterministic=deterministic, rngs=rngs)
        if not self.attention:
            return self.out.point(jnp.concatenate([out, bg], -1))
        x_key = jax.nn.elu(x) if self.elu_key_input else x
        key = self.key_res(jnp.concatenate([x_key, out, bg], -1), deterministic=deterministic, rngs=rngs)
        query = self.query_res(jnp.concatenate([out, bg], -1), deterministic=deterministic, rngs=rngs)
        attn = self.attn(query, key, deterministic=deterministic, rngs=rngs)
        return self.out_res(out, aux=attn, deterministic=deterministic, rngs=rngs)


class CondResNet(nnx.Module):
    """The conditioning network on a one-hot map (the bottom prior's top map, or the tokens of a
    quantized_vector condition): a same-padded conv and non-causal gated residual blocks."""

    def __init__(self, c: PixelSNAILConfig, in_ch: int, rngs: nnx.Rngs):
        k = self.kernel_size = c.cond_res_kernel
        self.conv = WNConv(in_ch, c.cond_res_channel, (k, k), rngs)
        self.res = nnx.List(
            [
                GatedResBlock(
                    c.cond_res_channel,
                    c.cond_res_channel,
                    k,
                    causal=False,
                    dropout=c.dropout,
                    rngs=rngs,
                    inplace_elu=c.torch_inplace_elu,
                )
                for _ in range(c.n_cond_res_block)
            ]
        )

    def __call__(self, x, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        k = self.kernel_size
        x = self.conv(x, ((k // 2, k // 2), (k // 2, k // 2)))
        for block in self.res:
            x = block(x, deterministic=deterministic, rngs=rngs)
        return x


class CondMLP(nnx.Module):
    """The vector condition's fully connected ReLU layers (TM-NET: -> 256 -> 128 -> 64), with
    `batchnorm` a BatchNorm (running statistics, PyTorch's eps) after each layer but the last."""

    def __init__(self, cond_dim: int, hidden: tuple[int, ...], rngs: nnx.Rngs, batchnorm: bool = False):
        dims = (cond_dim,) + tuple(hidden)
        self.layers = nnx.List(
            [nnx.Linear(a, b, kernel_init=_he_uniform, rngs=rngs) for a, b in zip(dims[:-1], dims[1:])]
        )
        norms = [nnx.BatchNorm(d, epsilon=1e-5, use_running_average=True, rngs=rngs) for d in dims[1:-1]]
        self.norms = nnx.List(norms if batchnorm else [])

    def __call__(self, x):
        for i, layer in enumerate(self.layers):
            x = layer(x)
            x = jax.nn.relu(self.norms[i](x) if i < len(self.norms) else x)
        return x


class CondCodebook(nnx.Variable):
    """The codebook of a quantized_vector condition (not a gradient-trained parameter)."""


class CondTokens(nnx.Module):
    """A quantized_vector condition (B, cond_dim) -> its token map (B, H/2, W/2) int: the (MLP'd) vector cut
    into tokens of cond_sub_dim, each the index of its nearest code, the row of tokens tiled over the grid."""

    def __init__(self, c: PixelSNAILConfig, rngs: nnx.Rngs):
        self.mlp = CondMLP(c.cond_dim, c.cond_hidden, rngs, c.cond_batchnorm) if c.cond_hidden else None
        self.embed = CondCodebook(jax.random.normal(rngs.params(), (c.cond_codes, c.cond_sub_dim)))
        self.grid = (c.height // 2, c.width // 2)

    def __call__(self, cond):
        x = self.mlp(cond) if self.mlp is not None else cond
        embed = self.embed[...]
        tokens = x.reshape(x.shape[0], -1, embed.shape[1])  # (B, T, sub_dim)
        dist = (tokens**2).sum(-1, keepdims=True) - 2 * tokens @ embed.T + (embed**2).sum(1)
        idx = jnp.argmin(dist, axis=-1)  # (B, T)
        h, w = self.grid
        return jnp.tile(idx[:, None, :], (1, h, w // idx.shape[1]))


class PixelSNAIL(nnx.Module):
    """Conditional PixelSNAIL; `__call__` gives teacher-forced logits for whole maps,
    `tmnet_jax.sampling.prior.sample` draws maps."""

    def __init__(self, config: PixelSNAILConfig, rngs: nnx.Rngs):
        c = config
        self.config = c
        k = c.kernel_size
        # Rows above (shifted down one row) and the same row to the left (shifted right one column).
        self.horizontal = WNConv(c.n_codes, c.channel, (k // 2, k), rngs)
        self.vertical = WNConv(c.n_codes, c.channel, ((k + 1) // 2, k // 2), rngs)
        self.blocks = nnx.List([PixelBlock(c, rngs) for _ in range(c.n_block)])
        self.cond_mlp = CondMLP(c.cond_dim, c.cond_hidden, rngs) if c.cond_kind == "vector" else None
        self.cond_tokens = CondTokens(c, rngs) if c.cond_kind == "quantized_vector" else None
        map_codes = c.cond_codes if c.cond_kind == "quantized_vector" else c.n_codes
        self.cond_net = CondResNet(c, map_codes, rngs) if c.cond_on_half_grid else None
        self.out_res = nnx.List(
            [
                GatedResBlock(
                    c.channel,
                    c.res_channel,
                    1,
                    causal=False,
                    dropout=c.dropout,
                    rngs=rngs,
                    inplace_elu=c.torch_inplace_elu,
                )
                for _ in range(c.n_out_res_block)
            ]
        )
        self.out = WNConv(c.channel, c.n_codes, (1, 1), rngs)
        if c.param_dtype != "float32":
            params = nnx.state(self, nnx.Param)
            nnx.update(self, jax.tree.map(lambda x: x.astype(c.param_dtype), params))

    def check_cond(self, cond, batch: int | None = None):
        """Raise ShapeError unless cond fits this model (batch-leading, as __call__ takes it)."""
        c = self.config
        if c.cond_kind == "none":
            if cond is not None:
                raise ShapeError("this PixelSNAIL is unconditioned (cond_kind 'none'); pass cond=None")
            return
        want = (c.cond_dim,) if c.cond_is_vector else (c.top_height, c.top_width)
        if c.cond_is_vector:
            what = f"a condition vector of size {c.cond_dim}"
        else:
            what = f"a {c.top_height}x{c.top_width} top index map"
        if cond is None:
            raise ShapeError(f"this PixelSNAIL (cond_kind {c.cond_kind!r}) needs {what}; got cond=None")
        shape = tuple(jnp.shape(cond))
        if len(shape) != len(want) + 1 or shape[1:] != want or (batch is not None and shape[0] != batch):
            lead = "B" if batch is None else str(batch)
            raise ShapeError(
                f"cond must have shape ({lead}, {', '.join(map(str, want))}) ({what} per sample), got {shape}"
            )
        if c.cond_kind == "top_map" and not jnp.issubdtype(jnp.asarray(cond).dtype, jnp.integer):
            raise ShapeError(f"the top index map must be integer, got dtype {jnp.asarray(cond).dtype}")

    def cond_features(self, cond, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """Conditioning features the residual blocks see: None, (B, 1, 1, C) for a vector,
        (B, H/2, W/2, C) on the half grid for a top map or a quantized vector (upsample with `upsample`)."""
        c = self.config
        if c.cond_kind == "none":
            return None
        if c.cond_kind == "vector":
            assert self.cond_mlp is not None
            return self.cond_mlp(jnp.asarray(cond, jnp.float32))[:, None, None, :].astype(c.dtype)
        if c.cond_kind == "quantized_vector":
            assert self.cond_tokens is not None
            onehot = jax.nn.one_hot(self.cond_tokens(jnp.asarray(cond, jnp.float32)), c.cond_codes, dtype=c.dtype)
        else:
            onehot = jax.nn.one_hot(cond, c.n_codes, dtype=c.dtype)
        assert self.cond_net is not None  # built for the half-grid kinds, "top_map" and "quantized_vector"
        return self.cond_net(onehot, deterministic=deterministic, rngs=rngs)

    @staticmethod
    def upsample(features):
        """Nearest 2x upsampling (B, h, w, C) -> (B, 2h, 2w, C)."""
        return jnp.repeat(jnp.repeat(features, 2, axis=1), 2, axis=2)

    def input_layer(self, onehot):
        """The first layer on one-hot codes (B, H, W, n_codes) -> (B, H, W, channel)."""
        k = self.config.kernel_size
        h = self.horizontal(onehot, ((k // 2 - 1, 0), (k // 2, k // 2)))
        v = self.vertical(onehot, (((k + 1) // 2 - 1, 0), (k // 2 - 1, 0)))
        h = jnp.pad(h, ((0, 0), (1, 0), (0, 0), (0, 0)))[:, :-1]  # shift down
        v = jnp.pad(v, ((0, 0), (0, 0), (1, 0), (0, 0)))[:, :, :-1]  # shift right
        return h + v

    def __call__(self, codes, cond=None, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """codes (B, H, W) int, cond None | (B, cond_dim) | (B, Ht, Wt) int -> logits (B, H, W, n_codes).

        Training (deterministic=False) needs `rngs` with a `dropout` stream: the
        modules hold no random state, so the train state stays plain arrays."""
        c = self.config
        shape = tuple(jnp.shape(codes))
        if len(shape) != 3 or shape[1:] != (c.height, c.width):
            raise ShapeError(f"codes must have shape (B, {c.height}, {c.width}), got {shape}")
        if not jnp.issubdtype(jnp.asarray(codes).dtype, jnp.integer):
            raise ShapeError(f"codes must be integer, got dtype {jnp.asarray(codes).dtype}")
        self.check_cond(cond, batch=shape[0])
        return self.first_rows_logits(codes, cond, deterministic, rngs)

    def first_rows_logits(self, codes, cond=None, deterministic: bool = True, rngs: nnx.Rngs | None = None):
        """The network on the first h <= H rows of a map only: codes (B, h, W) int -> logits (B, h, W, n_codes),
        equal to `__call__`'s first h rows (causality). The reference sampler runs this on the rows generated so
        far at every position (benchmarks/sampling.py times that); no checks, `__call__` makes them."""
        c = self.config
        batch, rows = codes.shape[:2]
        feats = self.cond_features(cond, deterministic, rngs)
        if c.cond_on_half_grid:
            feats = self.upsample(feats)[:, :rows]
        out = self.input_layer(jax.nn.one_hot(codes, c.n_codes, dtype=c.dtype))
        bg = jnp.broadcast_to(background(c.height, c.width)[:rows].astype(c.dtype), (batch, rows, c.width, 2))
        for block in self.blocks:
            out = block(out, bg, feats, deterministic=deterministic, rngs=rngs)
        for res_block in self.out_res:
            out = res_block(out, deterministic=deterministic, rngs=rngs)
        return self.out.point(jax.nn.elu(out)).astype(jnp.float32)


def token_nll(model: PixelSNAIL, codes, cond, deterministic: bool = True, rngs: nnx.Rngs | None = None):
    """Per-token negative log-likelihood in nats (B, H, W) of index maps `codes` (B, H, W) under the prior:
    the training loss (with dropout: deterministic=False and rngs) and the held-out NLL."""
    logits = model(codes, cond, deterministic=deterministic, rngs=rngs)
    label_logits = jnp.take_along_axis(logits, codes[..., None], axis=-1)[..., 0]
    return jax.nn.logsumexp(logits, axis=-1) - label_logits
