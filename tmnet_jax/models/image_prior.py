"""Image-guided top priors (paper Sec. 3.4): a PixelSNAIL whose condition vector ends with features of the
guide image inside the part's mask.

`ImagePrior` pairs the prior with the source of those features:
- "learned": `ImageEncoder`, a small convolutional network on the part's crop (B, S, S, 4) (RGB in [-1, 1]
  times the mask, then the mask; `tmnet_jax.data.image_condition.part_crops`), trained jointly with the prior
  through its likelihood, its parameters in the prior's checkpoint, followed by the crop's colour statistics
  (`colour_statistics`: what the prior can use from its first step, while the network learns);
- "vgg16": no encoder; the image input is already the VGG16 logits of the crop (B, 1000), computed from local
  weights.

`condition(cond, image)` = [cond, features] is what the PixelSNAIL sees; sampling computes it once per shape
and draws from `prior` as from any vector-conditioned prior. `prior_nll` is the loss and the held-out NLL of a
plain or an image-guided prior on a batch.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.crops import VGG16_FEATURES, crops_to_rgb
from tmnet_jax.models.pixelsnail import PixelSNAIL, token_nll


def colour_statistics(crops):
    """(B, COLOUR_STATISTICS) of part crops (B, S, S, 4) (RGB times the mask, then the mask): the mean and the
    standard deviation of each RGB channel over the mask (in [-1, 1] units) and the mask's share of the crop;
    zeros for an empty crop."""
    crops = jnp.asarray(crops, jnp.float32)
    rgb, mask = crops[..., :3], crops[..., 3:]
    area = mask.sum(axis=(1, 2))  # (B, 1)
    safe = jnp.maximum(area, 1e-6)
    mean = rgb.sum(axis=(1, 2)) / safe
    square = (rgb**2 / jnp.maximum(mask, 1e-6)).sum(axis=(1, 2)) / safe
    std = jnp.sqrt(jnp.maximum(square - mean**2, 0.0))
    coverage = area / (crops.shape[1] * crops.shape[2])
    return jnp.where(area > 0, jnp.concatenate([mean, std, coverage], axis=-1), 0.0)


class ImageEncoder(nnx.Module):
    """Part crops (B, S, S, in_channels) -> features (B, feature_dim + COLOUR_STATISTICS): 3x3 stride-2
    convolutions of `channels` with ReLU, the spatial mean, a linear layer; then `colour_statistics`."""

    def __init__(self, channels: tuple[int, ...], feature_dim: int, rngs: nnx.Rngs, in_channels: int = 4):
        dims = (in_channels, *channels)
        self.convs = nnx.List(
            [nnx.Conv(a, b, (3, 3), strides=(2, 2), padding=1, rngs=rngs) for a, b in zip(dims[:-1], dims[1:])]
        )
        self.out = nnx.Linear(dims[-1], feature_dim, rngs=rngs)
        self.in_channels = in_channels

    def __call__(self, crops):
        if crops.ndim != 4 or crops.shape[-1] != self.in_channels:
            raise ShapeError(f"image encoder: crops (B, S, S, {self.in_channels}) expected, got {tuple(crops.shape)}")
        x = jnp.asarray(crops, jnp.float32)
        for conv in self.convs:
            x = jax.nn.relu(conv(x))
        return jnp.concatenate([self.out(x.mean(axis=(1, 2))), colour_statistics(crops)], axis=-1)


class ImagePrior(nnx.Module):
    """A vector-conditioned PixelSNAIL (`prior`, cond_dim = base + image features) and its image encoder
    (None: the image input is a feature vector already)."""

    def __init__(self, prior: PixelSNAIL, encoder: ImageEncoder | None = None):
        self.prior, self.encoder = prior, encoder

    @property
    def config(self):
        return self.prior.config

    def condition(self, cond, image):
        """cond (B, C) and image (B, S, S, 4) crops (or (B, F) features without an encoder) -> (B, C + F)."""
        features = self.encoder(image) if self.encoder is not None else jnp.asarray(image, jnp.float32)
        return jnp.concatenate([jnp.asarray(cond, jnp.float32), features], axis=-1)


def vgg16_image_features(vgg16, crops: np.ndarray) -> np.ndarray:
    """VGG16 logits (P, 1000) float32 of part crops (P, S, S, 4) (premultiplied RGB resized to 224 x 224); zeros
    for a crop without mask (a part the image does not show, or no image)."""
    crops = np.asarray(crops, np.float32)
    shown = crops[..., 3].reshape(len(crops), -1).max(axis=1) > 0
    out = np.zeros((len(crops), VGG16_FEATURES), np.float32)
    if shown.any():
        rgb = jnp.asarray(crops_to_rgb(crops[shown]))
        out[shown] = np.asarray(vgg16(rgb, resize=True), np.float32)
    return out


def prior_nll(model, batch: dict, deterministic: bool = True, rngs: nnx.Rngs | None = None):
    """Per-token NLL in nats (B, H, W) of batch["codes"] under a PixelSNAIL (batch["cond"]) or an ImagePrior
    (batch["cond"] and batch["image"])."""
    if isinstance(model, ImagePrior):
        cond = model.condition(batch["cond"], batch["image"])
        return token_nll(model.prior, batch["codes"], cond, deterministic=deterministic, rngs=rngs)
    return token_nll(model, batch["codes"], batch.get("cond"), deterministic=deterministic, rngs=rngs)
