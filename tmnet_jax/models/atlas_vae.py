"""AtlasTextureVAE: a part's whole atlas as one image through a three-level VQ-VAE-2 (the paper's
Fig 18 ablation; `TextureVAEConfig.layout = "atlas"`).

The paper compares its six patches with feeding the whole (3l, 4l) texture image to the
TextureVAE, which needs a third level (as VQ-VAE-2 does for 1024 px images): at l = 256, index
maps of 24 x 32, 48 x 64 and 96 x 128. The model takes and returns the same six patches
(B, 6, l, l, C) as `TextureVAE`, so the losses, the data and every caller stay the same: it
places them into the atlas (the six cells off the cross are transparent black, -1), runs the
atlas through the network, and cuts the decoded atlas back into patches.

Levels (coarsest first): top, middle, bottom. Encoders run bottom -> middle -> top; the top code
is decoded to the middle level and joins the middle encoder output before its quantiser; the
middle and top codes are decoded to the bottom level and join the bottom encoder output; the
final decoder takes all three levels (the upper two upsampled).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx

from tmnet_jax.geometry.box import patch_origins
from tmnet_jax.models.texture_vae import (
    Decoder,
    Encoder,
    LevelStats,
    PartCodes,
    Quantizer,
    TextureVAE,
    TextureVAEConfig,
    _conv,
    _up,
)


def to_atlas(patches, fill: float = -1.0):
    """(..., 6, l, l, C) -> (..., 3l, 4l, C), JAX arrays (cells off the cross get `fill`)."""
    l = patches.shape[-2]
    atlas = jnp.full(patches.shape[:-4] + (3 * l, 4 * l, patches.shape[-1]), fill, patches.dtype)
    for p, (r, c) in enumerate(patch_origins(l)):
        atlas = atlas.at[..., r : r + l, c : c + l, :].set(patches[..., p, :, :, :])
    return atlas


def to_patches(atlas):
    """(..., 3h, 4h, C) -> the six cross cells (..., 6, h, h, C), JAX arrays (maps of any level)."""
    h = atlas.shape[-2] // 4
    return jnp.stack([atlas[..., r : r + h, c : c + h, :] for r, c in patch_origins(h)], axis=-4)


class AtlasTextureVAE(TextureVAE):
    """Three-level VQ-VAE-2 over whole atlases, with `TextureVAE`'s part-level interface."""

    def __init__(self, config: TextureVAEConfig, rngs: nnx.Rngs):  # its own layers: no TextureVAE.__init__
        c = config
        self.config = c
        width, d, td = c.hidden[-1], c.code_dim, c.top_downsamples
        self.enc_b = Encoder(c.channels, c.hidden, c.res_channels, c.res_blocks, rngs)
        self.enc_m = Encoder(width, (width,) * td, c.res_channels, c.res_blocks, rngs)
        self.enc_t = Encoder(width, (width,) * td, c.res_channels, c.res_blocks, rngs)
        self.pre_t = _conv(width, d, 1, rngs)
        self.quant_t = Quantizer(c.n_codes, d, rngs)
        self.dec_t = Decoder(d, width, d, td, c.res_channels, c.res_blocks, rngs)
        self.pre_m = _conv(width + d, d, 1, rngs)
        self.quant_m = Quantizer(c.n_codes, d, rngs)
        self.up_tm = nnx.List([_up(d, d, rngs) for _ in range(td)])
        self.dec_m = Decoder(2 * d, width, d, td, c.res_channels, c.res_blocks, rngs)
        self.pre_b = _conv(width + d, d, 1, rngs)
        self.quant_b = Quantizer(c.n_codes, d, rngs)
        self.up_t = nnx.List([_up(d, d, rngs) for _ in range(2 * td)])
        self.up_m = nnx.List([_up(d, d, rngs) for _ in range(td)])
        self.dec = Decoder(3 * d, width, c.channels, len(c.hidden), c.res_channels, c.res_blocks, rngs)

    def quantizers(self) -> tuple[Quantizer, ...]:
        return self.quant_t, self.quant_m, self.quant_b

    @staticmethod
    def _run(convs, x):
        for conv in convs:
            x = conv(x)
        return x

    def _encode_atlas(self, x):
        """Atlases (N, 3l, 4l, C) -> (quantised maps per level, index maps, z_e, commitment, LevelStats)."""
        h_b = self.enc_b(x)
        h_m = self.enc_m(h_b)
        z_t = self.pre_t(self.enc_t(h_m))
        q_t, i_t, c_t, n_t, s_t = self.quant_t(z_t)
        z_m = self.pre_m(jnp.concatenate([h_m, self.dec_t(q_t)], axis=-1))
        q_m, i_m, c_m, n_m, s_m = self.quant_m(z_m)
        below = self.dec_m(jnp.concatenate([q_m, self._run(self.up_tm, q_t)], axis=-1))
        z_b = self.pre_b(jnp.concatenate([h_b, below], axis=-1))
        q_b, i_b, c_b, n_b, s_b = self.quant_b(z_b)
        flat = lambda z: z.reshape(-1, z.shape[-1])  # noqa: E731
        stats = (LevelStats(n_t, s_t, flat(z_t)), LevelStats(n_m, s_m, flat(z_m)), LevelStats(n_b, s_b, flat(z_b)))
        return (q_t, q_m, q_b), (i_t, i_m, i_b), (z_t, z_m, z_b), c_t + c_m + c_b, stats

    def _decode_atlas(self, q_t, q_m, q_b):
        up = jnp.concatenate([self._run(self.up_t, q_t), self._run(self.up_m, q_m), q_b], axis=-1)
        return self.dec(up)

    def encode_parts(self, patches) -> PartCodes:
        _, maps, z_e, _, _ = self._encode_atlas(to_atlas(patches))
        return PartCodes(maps, z_e)

    def decode_parts(self, maps, quantise: bool = False):
        quants = self.quantizers()
        q = [quant(m)[0] if quantise else quant.lookup(m) for quant, m in zip(quants, maps)]
        return to_patches(self._decode_atlas(*q))

    def patch_means(self, z) -> jax.Array:
        return to_patches(z).mean(axis=(2, 3))

    def encode(self, patches):
        raise TypeError("an atlas TextureVAE encodes whole parts: use encode_parts((P, 6, l, l, C))")

    def decode(self, q_top, q_bottom):
        raise TypeError("an atlas TextureVAE decodes whole parts: use decode_parts(maps per level)")

    def __call__(self, patches):
        """patches (B, 6, l, l, C) -> (reconstruction (B, 6, l, l, C), commitment loss, LevelStats per level)."""
        q, _, _, commitment, stats = self._encode_atlas(to_atlas(patches))
        return to_patches(self._decode_atlas(*q)), commitment, stats


def make_texture_vae(config: TextureVAEConfig, rngs: nnx.Rngs) -> TextureVAE:
    """The TextureVAE of a config's layout: `TextureVAE` (patches) or `AtlasTextureVAE` (atlas)."""
    return AtlasTextureVAE(config, rngs) if config.layout == "atlas" else TextureVAE(config, rngs)
