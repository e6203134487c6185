"""Sampling part textures: the seed part first, then every other part conditioned on it.

`TextureModel.load(RUN)` reads RUN/texture_vae, RUN/encoded/index.json and the
four prior stages (model parameters only). For one shape, given each present
part's geometry vector (`tmnet_jax.data.conditions.part_geometry`):

1. seed part: top map ~ PixelSNAIL top/seed (condition: its geometry), bottom
   map ~ bottom/seed (condition: that top map), patches = TextureVAE decoder;
2. seed texture features: the decoded patches re-encoded by the TextureVAE
   (pooled z_e, as `tmnet encode` computes them on real patches), or the VGG16
   logits when the run was encoded with VGG16 weights (pass the same file);
3. the other parts, as one batch: top ~ top/others (condition: [geometry, seed
   texture features]), bottom ~ bottom/others, decoded.

Keys: the seed part draws from fold_in(key, 0), the other parts from
fold_in(key, 1) (each level from sub-key 0 / 1 of those), so a shape's textures
are a function of (key, geometry, temperature).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.data.conditions import prior_condition
from tmnet_jax.errors import TmnetError
from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.models.texture_vae import TextureVAE, texture_features
from tmnet_jax.sampling import sample
from tmnet_jax.train.config import RunConfig
from tmnet_jax.train.encode import vgg_features
from tmnet_jax.train.pixelsnail import ENCODED, load_prior, read_index
from tmnet_jax.train.state import model_of, split_model
from tmnet_jax.train.texture_vae import load_texture_vae


def _unstack(maps: jax.Array) -> jax.Array:
    """(P, 6 H, W) stacked index maps -> (6 P, H, W) per patch."""
    p, h6, w = maps.shape
    return maps.reshape(p * 6, h6 // 6, w)


@partial(jax.jit, static_argnums=0)
def _decode(graphdef, params, extra, top, bottom):
    patches = model_of(graphdef, params, extra).decode_codes(_unstack(top), _unstack(bottom))
    patches = jnp.clip(patches, -1.0, 1.0)
    return patches.reshape((top.shape[0], 6) + patches.shape[1:])


@partial(jax.jit, static_argnums=0)
def _features(graphdef, params, extra, patches):
    flat = patches.reshape((-1,) + patches.shape[2:])
    return texture_features(model_of(graphdef, params, extra).encode(flat))


def patches_to_uint8(patches: np.ndarray) -> np.ndarray:
    """Decoded patches (..., l, l, C) in [-1, 1] -> uint8, alpha thresholded at 0 (0 or 255)."""
    rgb = np.clip(np.rint((np.asarray(patches) + 1.0) * 127.5), 0, 255).astype(np.uint8)
    if rgb.shape[-1] == 4:
        rgb[..., 3] = np.where(np.asarray(patches)[..., 3] > 0.0, 255, 0)
    return rgb


@dataclass
class TextureModel:
    """The TextureVAE and the four priors of a run."""

    texture_vae: TextureVAE
    top_seed: PixelSNAIL
    bottom_seed: PixelSNAIL
    top_others: PixelSNAIL
    bottom_others: PixelSNAIL
    config: RunConfig
    feature_kind: str
    vgg16: nnx.Module | None = None

    @classmethod
    def load(cls, workdir: str | Path, vgg16: str | Path | None = None) -> "TextureModel":
        """Every texture stage of RUN (parameters only); vgg16: the weights file the run was encoded with, if any."""
        texture_vae, _, _ = load_texture_vae(workdir)
        index = read_index(Path(workdir) / ENCODED)
        priors = {(level, part): load_prior(workdir, level, part)[0] for level in ("top", "bottom") for part in ("seed", "others")}
        config = load_prior(workdir, "top", "seed")[1]
        kind = index.get("texture_features", "texture_vae")
        extractor = None
        if kind == "vgg16":
            if vgg16 is None:
                raise TmnetError(f"{workdir}: the priors were trained on VGG16 texture features; pass the same weights (--vgg16)")
            from tmnet_jax.models.vgg16 import VGG16Config, load_vgg16

            extractor = load_vgg16(vgg16, VGG16Config())
        return cls(texture_vae, priors["top", "seed"], priors["bottom", "seed"], priors["top", "others"],
                   priors["bottom", "others"], config, kind, extractor)

    def decode(self, top: np.ndarray, bottom: np.ndarray) -> np.ndarray:
        """Stacked index maps (P, 6 Ht, Wt), (P, 6 Hb, Wb) -> patches (P, 6, l, l, C) in [-1, 1]."""
        return np.asarray(_decode(*split_model(self.texture_vae), jnp.asarray(top), jnp.asarray(bottom)))

    def seed_features(self, patches: np.ndarray) -> np.ndarray:
        """Seed texture features (P, F) of patches (P, 6, l, l, C) in [-1, 1], as the priors were trained on."""
        if self.vgg16 is not None:
            return np.asarray(vgg_features(self.vgg16, jnp.asarray(patches, jnp.float32)))
        return np.asarray(_features(*split_model(self.texture_vae), jnp.asarray(patches, jnp.float32)))

    def _draw(self, top_model, bottom_model, cond: np.ndarray, key, temperature: float) -> tuple[np.ndarray, np.ndarray]:
        top = sample(top_model, jnp.asarray(cond), jax.random.fold_in(key, 0), temperature=temperature, batch=len(cond))
        bottom = sample(bottom_model, top, jax.random.fold_in(key, 1), temperature=temperature, batch=len(cond))
        return np.asarray(top), np.asarray(bottom)

    def sample_shape(self, geometry: dict[int, np.ndarray], key, temperature: float = 1.0,
                     shared: Mapping[int, int] | None = None) -> dict[int, dict]:
        """Textures of one shape: geometry maps present part index -> geometry vector (G,) (the seed
        part 0 must be present). Returns part -> {"patches" (6, l, l, C) in [-1, 1], "top", "bottom"}.

        shared: part -> another present part whose texture it reuses instead of sampling its own
        (the mirror partner of a symmetric pair, so that both legs of a pair match)."""
        if 0 not in geometry:
            raise TmnetError("texturing needs the seed part: every other part's texture is conditioned on it")
        shared = dict(shared or {})
        for target, source in shared.items():
            if target == 0 or target not in geometry or source not in geometry or source in shared:
                raise TmnetError(f"part {target} cannot take part {source}'s texture: both must be present, the "
                                 "seed part samples its own and a part that takes another's cannot pass it on")
        seed_top, seed_bottom = self._draw(self.top_seed, self.bottom_seed, prior_condition(geometry[0])[None],
                                           jax.random.fold_in(key, 0), temperature)
        seed_patches = self.decode(seed_top, seed_bottom)
        out = {0: {"patches": seed_patches[0], "top": seed_top[0], "bottom": seed_bottom[0]}}
        others = sorted(p for p in geometry if p != 0 and p not in shared)
        if others:
            feature = self.seed_features(seed_patches)[0]
            cond = prior_condition(np.stack([geometry[p] for p in others]), np.broadcast_to(feature, (len(others),) + feature.shape))
            top, bottom = self._draw(self.top_others, self.bottom_others, cond, jax.random.fold_in(key, 1), temperature)
            patches = self.decode(top, bottom)
            for k, p in enumerate(others):
                out[p] = {"patches": patches[k], "top": top[k], "bottom": bottom[k]}
        for target, source in shared.items():
            out[target] = out[source]
        return out


def geometry_vectors(kind: str, exists: np.ndarray, part_latents: np.ndarray | None = None,
                     features: np.ndarray | None = None, structure: np.ndarray | None = None) -> dict[int, np.ndarray]:
    """Present part index -> geometry vector (`part_geometry` of `kind`) of one shape: exists (n,),
    part_latents (n, d) for "part_latent"; normalised features (n, N, 9) and structure (n, 2n+9) for "descriptor"."""
    from tmnet_jax.data.conditions import part_geometry

    n = len(exists)
    out = {}
    for p in np.flatnonzero(exists):
        p = int(p)
        if kind == "part_latent":
            out[p] = part_geometry(kind, p, n, latent=part_latents[p])
        else:
            out[p] = part_geometry(kind, p, n, features=features[p], structure_row=structure[p])
    return out
