"""Seed-texture features: the texture half of the PixelSNAIL priors' condition for the
parts after the seed part (docs/models.md#seed-texture-features).

`seed_features(texture_vae, patches, vgg16)` is the one function that picks the
feature, for `tmnet encode` (the priors' training data) and for sampling alike:
the VGG16 logits below when a VGG16 is given, else the pooled TextureVAE z_e.

`seed_texture_features(patches, extractor)` maps one part's six RGBA patches to one
flat vector. With a VGG16 (`tmnet_jax.models.vgg16.load_vgg16`, torchvision's
ImageNet weights from a local file) it is the authors' feature: the 1000 ImageNet
logits of each of the six RGB patches, resized to 224 x 224, concatenated in patch
order -> 6000 values per part.

Alpha: the RGB of every patch is premultiplied by its alpha before extraction, so
transparent texels are black (the baked atlases fill them with the nearest opaque
color, which is not part of the texture). Alpha is first thresholded at 0 in
[-1, 1] (0.5 in [0, 1]), the rule the decoded patches are post-processed with and
the binary alpha the data already has, so the same function gives the same feature
for a training patch and for a decoded sample of it. Use this function at training
*and* at sampling: the authors premultiply only when extracting latents, not in
training (docs/models.md#known-defects-of-the-authors-code); here both paths share this one rule.

Without a VGG16 weights file the default seed-texture feature is the self-contained
TextureVAE one, `tmnet_jax.models.texture_vae.texture_features` (spatial means of the
encoder's z_e per patch and level; no external weights).
"""

from __future__ import annotations

from functools import partial
from typing import Protocol

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.models.texture_vae import TextureVAE, part_texture_features
from tmnet_jax.program_cache import kept


class ImageFeatureExtractor(Protocol):
    """images (N, H, W, 3) RGB in [0, 1] -> features (N, K); `resize` to the
    extractor's input size first (VGG16: 224 x 224). `VGG16` is one."""

    def __call__(self, images: jax.Array, resize: bool = ...) -> jax.Array: ...


def premultiplied_rgb(patches) -> jax.Array:
    """Patches (..., l, l, C) in [-1, 1] (C = 4 RGBA, or 3 RGB for cars) -> RGB
    (..., l, l, 3) in [0, 1], clipped, times the binary alpha (alpha > 0 in [-1, 1]).
    Three-channel patches have no alpha and are only mapped to [0, 1]."""
    if patches.shape[-1] not in (3, 4):
        raise ShapeError(
            f"seed texture: expected RGBA or RGB patches (last axis 4 or 3), got shape {tuple(patches.shape)}"
        )
    rgb = jnp.clip((patches[..., :3] + 1.0) * 0.5, 0.0, 1.0)
    if patches.shape[-1] == 4:
        rgb = rgb * (patches[..., 3:] > 0).astype(rgb.dtype)
    return rgb


def seed_texture_features(patches, extractor: ImageFeatureExtractor, resize: bool = True) -> jax.Array:
    """One part's six patches (6, l, l, C) or a batch of parts (B, 6, l, l, C) in [-1, 1]
    -> (6 K,) or (B, 6 K): the extractor's K features of each premultiplied RGB patch,
    concatenated in patch order (features [k K, (k + 1) K) are patch k's). For VGG16,
    K = 1000 logits -> 6000 values per part. resize: passed to the extractor (VGG16:
    resize to 224 x 224 first, as the authors do)."""
    single = patches.ndim == 4
    batch = patches[None] if single else patches
    if batch.ndim != 5 or batch.shape[1] != 6:
        raise ShapeError(
            f"seed texture: expected patches (6, l, l, C) or (B, 6, l, l, C), got shape {tuple(patches.shape)}"
        )
    b = batch.shape[0]
    rgb = premultiplied_rgb(batch).reshape((b * 6,) + batch.shape[2:4] + (3,))
    feats = extractor(rgb, resize=resize)
    if feats.ndim != 2 or feats.shape[0] != b * 6:
        raise ShapeError(
            f"seed texture: extractor returned shape {tuple(feats.shape)} for {b * 6} patches, expected ({b * 6}, K)"
        )
    flat = feats.reshape(b, 6 * feats.shape[1])
    return flat[0] if single else flat


@partial(jax.jit, static_argnums=0)
def _vgg_features(graphdef, state, patches):
    return seed_texture_features(patches, nnx.merge(graphdef, state))


def vgg_features(extractor: nnx.Module, patches) -> jax.Array:
    """(P, 6, l, l, 4) in [-1, 1] -> (P, 6000) VGG16 logits of the premultiplied RGB patches."""
    graphdef, state = nnx.split(extractor)
    return _vgg_features(graphdef, state, patches)


@kept
def _pooled_z_e(graphdef, params, extra, patches):
    model = model_of(graphdef, params, extra)
    return part_texture_features(model, model.encode_parts(patches))


def seed_features(texture_vae: TextureVAE, patches, vgg16: nnx.Module | None = None) -> np.ndarray:
    """Seed-texture features (P, F) of parts' patches (P, 6, l, l, C) in [-1, 1]: with a VGG16, its logits
    (F = 6000); without, the TextureVAE's pooled z_e (`texture_features`, F = 12 D)."""
    patches = np.asarray(patches, np.float32)
    if vgg16 is not None:
        return np.asarray(vgg_features(vgg16, patches))
    return np.asarray(_pooled_z_e(*split_model(texture_vae), patches))
