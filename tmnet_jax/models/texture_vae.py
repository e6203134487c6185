"""TextureVAE: a two-level VQ-VAE-2 over the six RGBA patches of a part (docs/models.md#texturevae).

Flax NNX modules with a pure boundary. The codebooks are `Codebook` variables,
kept out of the optimizer (split the model with `nnx.Param` for gradients and
`Codebook` for the EMA state). The forward pass does not change them: it
returns per-level assignment statistics (counts and sums) that a training step
reduces across devices (`lax.psum`) and feeds to the pure `ema_update`, and
encoder outputs for `reseed_dead_codes`. Quantisation uses the straight-through
estimator and a commitment loss with weight beta.

Shapes: patches (B, 6, l, l, C) in [-1, 1] (C = 4 RGBA, 3 for cars); the
network runs on the B*6 patches (NHWC). With the defaults (l = 256, three
bottom and one top downsampling) the bottom index map is 32 x 32 and the top
one 16 x 16 per patch.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.geometry.box import seam_texel_indices
from tmnet_jax.models.conv import Conv, PointwiseConv, StridedConv, UpConv, conv_jit
from tmnet_jax.models.pure import model_of, split_model


@dataclass(frozen=True)
class TextureVAEConfig:
    """Sizes and loss weights of the TextureVAE.

    channels: in / out image channels (4 RGBA; 3 for cars).
    hidden: channels of the bottom encoder's stride-2 convolutions, one per
        downsampling (the authors': 32, 64, 128 -> 256 px becomes 32 x 32).
    top_downsamples: stride-2 convolutions from the bottom to the top level.
    top_hidden: their widths (() = the bottom's last width each; rosinality's and the
        authors' code: half of it, (64,) for 128, then a 3x3 conv back to the full width).
    res_channels, res_blocks: the residual blocks after each encoder.
    torch_inplace_relu: reproduce a side effect of the authors' PyTorch code, whose in-place
        ReLU overwrites a residual block's input: blocks return relu(x) + branch instead of
        x + branch. Only for running weights converted from the authors' code.
    n_codes, code_dim: codebook size and dimension (both levels).
    decay, eps: EMA codebook decay and Laplace smoothing.
    beta: commitment loss weight. seam_weight: weight of the seam loss.
    hole_weight: weight of an extra loss term, the mean alpha error on texels whose
        target is transparent (alpha channel only, 4 channels only). Holes such as a
        slatted back's gaps are a few per cent of the texels; with the plain L1 alone the
        decoder paints them opaque (0 of 17,000 hole texels of chair backs survived).
    dead_threshold: codes whose EMA count (assignments per step, smoothed) falls
        below this are re-seeded from encoder outputs of the batch.
    dead_fraction: also re-seed codes used less than this fraction of the mean
        code's EMA count (0 = off): moves rarely used codes to where the data is.
    layout: "patches" (the six patches encoded one by one, two levels) or "atlas" (the
        whole (3l, 4l) atlas as one image with a three-level hierarchy, the paper's Fig 18
        ablation: `tmnet_jax.models.atlas_vae`). Each further level is `top_downsamples`
        stride-2 convolutions above the one below.
    """

    channels: int = 4
    hidden: tuple[int, ...] = (32, 64, 128)
    top_downsamples: int = 1
    top_hidden: tuple[int, ...] = ()
    res_channels: int = 32
    res_blocks: int = 2
    n_codes: int = 256
    code_dim: int = 64
    decay: float = 0.99
    eps: float = 1e-5
    beta: float = 0.25
    seam_weight: float = 1.0
    hole_weight: float = 0.0
    dead_threshold: float = 1.0
    dead_fraction: float = 0.0
    layout: str = "patches"
    torch_inplace_relu: bool = False

    def __post_init__(self):
        if self.top_hidden and len(self.top_hidden) != self.top_downsamples:
            raise ValueError(
                f"TextureVAEConfig: top_hidden {self.top_hidden} needs one width per top downsampling "
                f"({self.top_downsamples})"
            )

    @property
    def top_widths(self) -> tuple[int, ...]:
        """Widths of the top encoder's stride-2 convolutions."""
        return tuple(self.top_hidden) or (self.hidden[-1],) * self.top_downsamples

    @property
    def levels(self) -> tuple[str, ...]:
        """The index-map levels, coarsest first."""
        return ("top", "bottom") if self.layout == "patches" else ("top", "middle", "bottom")

    def grid(self, l: int) -> tuple[int, int]:
        """(bottom, top) index-map size (per patch side) for patches of l x l texels."""
        bottom = l // 2 ** len(self.hidden)
        return bottom, bottom // 2 ** (self.top_downsamples * (len(self.levels) - 1))

    def map_shapes(self, l: int) -> dict[str, tuple[int, int]]:
        """Level -> the (H, W) of one part's index map as stored: the six patches' maps stacked
        vertically (6 h, h), or the atlas's (3 h, 4 h), h the level's size per patch side."""
        h = l // 2 ** len(self.hidden)
        sizes = {}
        for level in reversed(self.levels):
            sizes[level] = (6 * h, h) if self.layout == "patches" else (3 * h, 4 * h)
            h //= 2**self.top_downsamples
        return {level: sizes[level] for level in self.levels}


# The reference networks, for their weights (`tmnet_jax.models.convert.vqvae`): rosinality's VQVAE defaults
# (RGB, channel 128, bottom stride 4, 512 codes) and the authors' (RGBA, channel 128, bottom stride 8, 256 codes,
# residual blocks with an in-place ReLU).
TEXTURE_VAE_PRESETS: dict[str, TextureVAEConfig] = {
    "tmnet": TextureVAEConfig(),
    "rosinality": TextureVAEConfig(channels=3, hidden=(64, 128), top_hidden=(64,), n_codes=512),
    "tmnet-pytorch": TextureVAEConfig(top_hidden=(64,), torch_inplace_relu=True),
}


def texture_vae_preset(name: str, **overrides) -> TextureVAEConfig:
    """The TextureVAEConfig of a preset ("tmnet", "rosinality", "tmnet-pytorch") with some fields replaced."""
    if name not in TEXTURE_VAE_PRESETS:
        raise ValueError(f"unknown TextureVAE preset {name!r}; expected one of: {', '.join(TEXTURE_VAE_PRESETS)}")
    return replace(TEXTURE_VAE_PRESETS[name], **overrides)


# ReLU networks keep their activation scale with He initialisation; with the default
# LeCun init the encoder output shrinks ~16x through the stack and every vector
# falls into one code at the start (codebook collapse).
_HE = nnx.initializers.he_normal()


def _conv(a: int, b: int, kernel: int, rngs: nnx.Rngs) -> nnx.Conv:
    if kernel == 1:
        return PointwiseConv(a, b, kernel_init=_HE, rngs=rngs)
    return Conv(a, b, kernel, kernel_init=_HE, rngs=rngs)


def _down(a: int, b: int, rngs: nnx.Rngs) -> StridedConv:
    return StridedConv(a, b, kernel_init=_HE, rngs=rngs)


def _up(a: int, b: int, rngs: nnx.Rngs) -> UpConv:
    return UpConv(a, b, kernel_init=_HE, rngs=rngs)


class Codebook(nnx.Variable):
    """EMA codebook state (kept out of the optimizer)."""


class ResBlock(nnx.Module):
    """x + conv1x1(relu(conv3x3(relu(x)))) (relu(x) + ... with `inplace_relu`, the authors' code)."""

    def __init__(self, channels: int, res_channels: int, rngs: nnx.Rngs, inplace_relu: bool = False):
        self.conv1 = _conv(channels, res_channels, 3, rngs)
        self.conv2 = _conv(res_channels, channels, 1, rngs)
        self.inplace_relu = inplace_relu

    def __call__(self, x):
        r = jax.nn.relu(x)
        return (r if self.inplace_relu else x) + self.conv2(jax.nn.relu(self.conv1(r)))


class Encoder(nnx.Module):
    """Stride-2 4x4 convolutions (one per entry of `widths`), a 3x3 conv to `out` channels (default: the
    last width), residual blocks."""

    def __init__(
        self,
        in_ch: int,
        widths: tuple[int, ...],
        res_channels: int,
        res_blocks: int,
        rngs: nnx.Rngs,
        out: int | None = None,
        inplace_relu: bool = False,
    ):
        chans = (in_ch,) + tuple(widths)
        out = chans[-1] if out is None else out
        self.down = nnx.List([_down(a, b, rngs) for a, b in zip(chans[:-1], chans[1:])])
        self.conv = _conv(chans[-1], out, 3, rngs)
        self.res = nnx.List([ResBlock(out, res_channels, rngs, inplace_relu) for _ in range(res_blocks)])

    def __call__(self, x):
        for conv in self.down:
            x = jax.nn.relu(conv(x))
        x = self.conv(x)
        for block in self.res:
            x = block(x)
        return jax.nn.relu(x)


class Decoder(nnx.Module):
    """3x3 conv, residual blocks, then stride-2 transposed convolutions up to `out_ch`."""

    def __init__(
        self,
        in_ch: int,
        width: int,
        out_ch: int,
        ups: int,
        res_channels: int,
        res_blocks: int,
        rngs: nnx.Rngs,
        inplace_relu: bool = False,
    ):
        self.conv = _conv(in_ch, width, 3, rngs)
        self.res = nnx.List([ResBlock(width, res_channels, rngs, inplace_relu) for _ in range(res_blocks)])
        widths = [max(width // 2**k, 8) for k in range(ups)] + [out_ch]
        self.up = nnx.List([_up(a, b, rngs) for a, b in zip(widths[:-1], widths[1:])])

    def __call__(self, x):
        x = self.conv(x)
        for block in self.res:
            x = block(x)
        x = jax.nn.relu(x)
        for k, conv in enumerate(self.up):
            x = conv(x)
            if k < len(self.up) - 1:
                x = jax.nn.relu(x)
        return x


class Quantizer(nnx.Module):
    """Nearest-code vector quantisation with an EMA codebook (n_codes x code_dim)."""

    def __init__(self, n_codes: int, code_dim: int, rngs: nnx.Rngs):
        embed = jax.random.normal(rngs.params(), (n_codes, code_dim))  # as rosinality; unused codes are re-seeded
        self.embed = Codebook(embed)
        self.cluster_size = Codebook(jnp.zeros((n_codes,)))
        self.embed_avg = Codebook(embed)

    def __call__(self, z):
        """z (..., D) -> (straight-through z_q, indices (...), commitment mse, counts (K,), sums (K, D))."""
        embed = self.embed[...]
        flat = z.reshape(-1, z.shape[-1])
        dist = (flat**2).sum(1, keepdims=True) - 2 * flat @ embed.T + (embed**2).sum(1)[None]
        idx = jnp.argmin(dist, axis=1)
        onehot = jax.nn.one_hot(idx, embed.shape[0], dtype=flat.dtype)
        z_q = embed[idx].reshape(z.shape)
        commitment = jnp.mean((jax.lax.stop_gradient(z_q) - z) ** 2)
        z_st = z + jax.lax.stop_gradient(z_q - z)
        counts = onehot.sum(0)
        sums = onehot.T @ jax.lax.stop_gradient(flat)
        return z_st, idx.reshape(z.shape[:-1]), commitment, counts, sums

    def lookup(self, idx):
        """Code vectors (..., D) of indices (...)."""
        return self.embed[...][idx]


def ema_update(cluster_size, embed_avg, counts, sums, decay: float, eps: float):
    """The EMA codebook update (closed form, as in VQ-VAE-2):

        N <- decay N + (1 - decay) counts;  m <- decay m + (1 - decay) sums
        e_k = m_k / ((N_k + eps) / (sum N + K eps) * sum N)

    cluster_size (K,), embed_avg (K, D), counts (K,), sums (K, D) ->
    (cluster_size, embed_avg, embed). Pass psum-reduced counts and sums in a
    data-parallel step.
    """
    cluster_size = decay * cluster_size + (1.0 - decay) * counts
    embed_avg = decay * embed_avg + (1.0 - decay) * sums
    n = cluster_size.sum()
    k = cluster_size.shape[0]
    smoothed = (cluster_size + eps) / (n + k * eps) * n
    return cluster_size, embed_avg, embed_avg / smoothed[:, None]


def pick_candidates(z, key, k: int, axis_name: str | None = None):
    """k rows drawn uniformly from encoder outputs z (M, D) -> (k, D).

    With `axis_name` (inside shard_map), z is this device's shard of a batch split
    in order over that axis: the rows are drawn from the whole batch and every
    device gets the rows one device holding the whole batch would draw.
    """
    m = z.shape[0]
    if axis_name is None:
        return z[jax.random.randint(key, (k,), 0, m)]
    n_devices = jax.lax.psum(1, axis_name)
    pick = jax.random.randint(key, (k,), 0, m * n_devices) - jax.lax.axis_index(axis_name) * m
    mine = (pick >= 0) & (pick < m)
    rows = jnp.where(mine[:, None], z[jnp.clip(pick, 0, m - 1)], 0.0)
    return jax.lax.psum(rows, axis_name)


def reseed_dead_codes(cluster_size, embed_avg, embed, fresh, threshold):
    """Replace codes with an EMA count below `threshold` by fresh vectors (K, D)
    (drawn from encoder outputs). A re-seeded code starts with an EMA count of
    max(threshold, 1), so it stays while it is used at least that often."""
    dead = cluster_size < threshold
    start = jnp.maximum(threshold, 1.0)
    embed = jnp.where(dead[:, None], fresh, embed)
    embed_avg = jnp.where(dead[:, None], fresh * start, embed_avg)
    cluster_size = jnp.where(dead, start, cluster_size)
    return cluster_size, embed_avg, embed


@dataclass
class LevelStats:
    """What one forward pass saw at one level: code counts (K,), code sums (K, D), encoder outputs (M, D)."""

    counts: jax.Array
    sums: jax.Array
    z: jax.Array


jax.tree_util.register_dataclass(LevelStats, data_fields=["counts", "sums", "z"], meta_fields=[])


@dataclass
class Encoded:
    """Encoding of N patches: index maps and the continuous pre-quantisation maps z_e."""

    top: jax.Array  # (N, Ht, Wt) int
    bottom: jax.Array  # (N, Hb, Wb) int
    z_e_top: jax.Array  # (N, Ht, Wt, D)
    z_e_bottom: jax.Array  # (N, Hb, Wb, D)


jax.tree_util.register_dataclass(Encoded, data_fields=["top", "bottom", "z_e_top", "z_e_bottom"], meta_fields=[])


@dataclass
class PartCodes:
    """Encodings of P parts, per level (coarsest first): index maps (P, H, W) int and z_e (P, H, W, D), in the
    stored layout of `TextureVAEConfig.map_shapes`."""

    maps: tuple[jax.Array, ...]
    z_e: tuple[jax.Array, ...]


jax.tree_util.register_dataclass(PartCodes, data_fields=["maps", "z_e"], meta_fields=[])


class TextureVAE(nnx.Module):
    """Two-level VQ-VAE-2 (rosinality's structure): bottom and top encoders, a top
    decoder feeding the bottom quantiser, and a decoder from both levels."""

    def __init__(self, config: TextureVAEConfig, rngs: nnx.Rngs):
        c = config
        self.config = c
        top_width = c.hidden[-1]
        res: dict[str, Any] = dict(
            res_channels=c.res_channels, res_blocks=c.res_blocks, rngs=rngs, inplace_relu=c.torch_inplace_relu
        )
        self.enc_b = Encoder(c.channels, c.hidden, **res)
        self.enc_t = Encoder(top_width, c.top_widths, out=top_width, **res)
        self.pre_t = _conv(top_width, c.code_dim, 1, rngs)
        self.quant_t = Quantizer(c.n_codes, c.code_dim, rngs)
        self.dec_t = Decoder(c.code_dim, top_width, c.code_dim, c.top_downsamples, **res)
        self.pre_b = _conv(top_width + c.code_dim, c.code_dim, 1, rngs)
        self.quant_b = Quantizer(c.n_codes, c.code_dim, rngs)
        self.up_t = nnx.List([_up(c.code_dim, c.code_dim, rngs) for _ in range(c.top_downsamples)])
        self.dec = Decoder(2 * c.code_dim, top_width, c.channels, len(c.hidden), **res)

    def _encode(self, x):
        h_b = self.enc_b(x)
        z_t = self.pre_t(self.enc_t(h_b))
        q_t, i_t, c_t, n_t, s_t = self.quant_t(z_t)
        z_b = self.pre_b(jnp.concatenate([h_b, self.dec_t(q_t)], axis=-1))
        q_b, i_b, c_b, n_b, s_b = self.quant_b(z_b)
        stats = (
            LevelStats(n_t, s_t, z_t.reshape(-1, z_t.shape[-1])),
            LevelStats(n_b, s_b, z_b.reshape(-1, z_b.shape[-1])),
        )
        return q_t, q_b, Encoded(i_t, i_b, z_t, z_b), c_t + c_b, stats

    def decode(self, q_top, q_bottom):
        """Patches (N, l, l, C) from quantised (or interpolated z_e) maps (N, Ht, Wt, D), (N, Hb, Wb, D)."""
        up = q_top
        for conv in self.up_t:
            up = conv(up)
        return self.dec(jnp.concatenate([up, q_bottom], axis=-1))

    def decode_codes(self, top, bottom):
        """Patches (N, l, l, C) from index maps (N, Ht, Wt), (N, Hb, Wb)."""
        return self.decode(self.quant_t.lookup(top), self.quant_b.lookup(bottom))

    def decode_z_e(self, z_top, z_bottom):
        """Patches (N, l, l, C) from continuous maps z_e (N, Ht, Wt, D), (N, Hb, Wb, D) (e.g. blended
        encodings of two textures): each map is quantised to its nearest codes first."""
        return self.decode(self.quant_t(z_top)[0], self.quant_b(z_bottom)[0])

    def encode(self, patches) -> Encoded:
        """Index maps and z_e of patches (N, l, l, C)."""
        return self._encode(patches)[2]

    @property
    def levels(self) -> tuple[str, ...]:
        return self.config.levels

    def quantizers(self) -> tuple[Quantizer, ...]:
        """The quantisers, in `levels` order."""
        return self.quant_t, self.quant_b

    def encode_parts(self, patches) -> PartCodes:
        """Parts' patches (P, 6, l, l, C) -> their index maps and z_e per level, as stored (`map_shapes`)."""
        e = self.encode(patches.reshape((-1,) + patches.shape[2:]))
        p = patches.shape[0]
        stack = lambda x: x.reshape((p, 6 * x.shape[1]) + x.shape[2:])  # noqa: E731
        return PartCodes((stack(e.top), stack(e.bottom)), (stack(e.z_e_top), stack(e.z_e_bottom)))

    def decode_parts(self, maps, quantise: bool = False):
        """Parts' patches (P, 6, l, l, C) from their index maps per level (P, H, W) as stored, or (quantise) from
        continuous maps z_e (P, H, W, D) (quantised to their nearest codes first)."""
        p = maps[0].shape[0]
        unstack = lambda x: x.reshape((p * 6, x.shape[1] // 6) + x.shape[2:])  # noqa: E731
        top, bottom = (unstack(m) for m in maps)
        out = self.decode_z_e(top, bottom) if quantise else self.decode_codes(top, bottom)
        return out.reshape((p, 6) + out.shape[1:])

    def patch_means(self, z) -> jax.Array:
        """Stored-layout maps (P, H, W, D) -> the spatial mean over each of the six patches (P, 6, D)."""
        return z.reshape((z.shape[0], 6, z.shape[1] // 6) + z.shape[2:]).mean(axis=(2, 3))

    def __call__(self, patches):
        """patches (B, 6, l, l, C) -> (reconstruction (B, 6, l, l, C), commitment loss, (top, bottom) LevelStats)."""
        x = patches.reshape((-1,) + patches.shape[2:])
        q_t, q_b, _, commitment, stats = self._encode(x)
        recon = self.decode(q_t, q_b)
        return recon.reshape(patches.shape), commitment, stats


def seam_loss(patches):
    """Mean |difference| over the 12 seam border pairs of parts' patches (B, 6, l, l, C)."""
    l = patches.shape[-2]
    idx_a, idx_b = (jnp.asarray(i) for i in seam_texel_indices(l))
    flat = patches.reshape(patches.shape[:-4] + (6 * l * l, patches.shape[-1]))
    return jnp.mean(jnp.abs(flat[..., idx_a, :] - flat[..., idx_b, :]))


def hole_loss(recon, target):
    """Mean alpha error (..., C >= 4 channels, alpha last, in [-1, 1]) over all texels, counting
    only texels whose target is transparent (alpha < 0)."""
    holes = target[..., 3] < 0
    return jnp.mean(jnp.where(holes, jnp.abs(recon[..., 3] - target[..., 3]), 0.0))


def texture_losses(recon, target, commitment, config: TextureVAEConfig) -> dict[str, jax.Array]:
    """L1 reconstruction, hole (RGBA only), seam and commitment losses and their weighted total."""
    l1 = jnp.mean(jnp.abs(recon - target))
    seam = seam_loss(recon)
    holes = hole_loss(recon, target) if config.channels >= 4 else jnp.zeros(())
    total = l1 + config.hole_weight * holes + config.seam_weight * seam + config.beta * commitment
    return {"loss": total, "l1": l1, "hole": holes, "seam": seam, "commitment": commitment}


def apply_codebook_updates(model: TextureVAE, stats, key, reseed: bool = True, axis_name: str | None = None) -> None:
    """EMA-update every level's codebook in place from LevelStats whose counts and sums are
    already reduced over devices; optionally re-seed dead codes from `level.z`
    (this device's encoder outputs; `axis_name` names the data axis in shard_map)."""
    c = model.config
    quantizers = model.quantizers()
    for quant, level, k in zip(quantizers, stats, jax.random.split(key, len(quantizers))):
        n, m, e = ema_update(quant.cluster_size[...], quant.embed_avg[...], level.counts, level.sums, c.decay, c.eps)
        if reseed:
            fresh = pick_candidates(level.z, k, c.n_codes, axis_name)
            threshold = jnp.maximum(c.dead_threshold, c.dead_fraction * n.mean())
            n, m, e = reseed_dead_codes(n, m, e, fresh, threshold)
        quant.cluster_size[...] = n
        quant.embed_avg[...] = m
        quant.embed[...] = e


def perplexity(counts) -> jax.Array:
    """exp(entropy) of a code-usage histogram (K,): the effective number of codes used."""
    p = counts / jnp.maximum(counts.sum(), 1e-12)
    return jnp.exp(-jnp.sum(jnp.where(p > 0, p * jnp.log(jnp.where(p > 0, p, 1.0)), 0.0)))


def part_texture_features(model: TextureVAE, codes: PartCodes) -> jax.Array:
    """Parts' texture descriptors (P, 6 * 2 * D) from their encodings (`encode_parts`): per patch, the spatial
    means of z_e at the top and the bottom level (for patches, the same as `texture_features`)."""
    top, bottom = model.patch_means(codes.z_e[0]), model.patch_means(codes.z_e[-1])
    per_patch = jnp.concatenate([top, bottom], axis=-1)
    return per_patch.reshape(per_patch.shape[0], -1)


def texture_features(encoded: Encoded) -> jax.Array:
    """A part's texture descriptor from the encodings of its six patches (6N patches in
    part order) -> (N, 6 * 2 * D): per patch, the spatial means of z_e at the top and
    bottom level. The self-contained seed-texture feature (no external weights)."""
    top = encoded.z_e_top.mean(axis=(1, 2))
    bottom = encoded.z_e_bottom.mean(axis=(1, 2))
    per_patch = jnp.concatenate([top, bottom], axis=-1)
    return per_patch.reshape(-1, 6 * per_patch.shape[-1])


@partial(conv_jit, static_argnums=0)
def _reconstruct(graphdef, params, extra, patches):
    model = model_of(graphdef, params, extra)
    codes = model.encode_parts(patches)
    return jnp.clip(model.decode_parts(codes.maps), -1.0, 1.0), codes.maps


def reconstruct(model: TextureVAE, patches: np.ndarray) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
    """patches (B, 6, l, l, C) in [-1, 1] -> (decoded patches clipped to [-1, 1], the index maps per level
    (B, H, W) in the stored layout of `TextureVAEConfig.map_shapes`, coarsest first)."""
    recon, maps = _reconstruct(*split_model(model), jnp.asarray(patches))
    return np.asarray(recon), tuple(np.asarray(m) for m in maps)
