"""LPIPS v0.1 with the VGG16 trunk (the `lpips` package's `LPIPS(net="vgg")`) as a Flax NNX module: the
perceptual distance between two images, for the paper's autoencoding and diversity tables.

What it computes, as the lpips package does: images in [-1, 1] are shifted and scaled per channel
((x - shift) / scale, shift (-0.030, -0.088, -0.188), scale (0.458, 0.448, 0.450)); the VGG16 convolutions
(torchvision's `features`) give the activations after the last ReLU of each of the five stages (relu1_2,
relu2_2, relu3_3, relu4_3, relu5_3, before each stage's max pool); each is normalised to unit length over
its channels (eps 1e-10), the squared difference of the two images' activations is weighted per channel by
that stage's linear head (a 1 x 1 convolution without bias), averaged over the image, and the five stages
are summed. Dropout before the heads is the identity at evaluation.

Weights: nothing is downloaded. On a machine with torch, torchvision and lpips, write one .npz holding
torchvision's ImageNet VGG16 convolutions and the lpips package's v0.1 heads, and pass it to `load_lpips`:

    import os, lpips, torch, torchvision, numpy as np
    vgg = torchvision.models.vgg16(weights="IMAGENET1K_V1").state_dict()
    heads = torch.load(os.path.join(os.path.dirname(lpips.__file__), "weights/v0.1/vgg.pth"), map_location="cpu")
    arrays = {k: v.numpy() for k, v in vgg.items() if k.startswith("features.")}
    np.savez("lpips_vgg.npz", **arrays, **{k: v.numpy() for k, v in heads.items()})

Keys: `features.{i}.weight` / `.bias` of the 13 convolutions (as `tmnet_jax.models.vgg16`) and
`lin{k}.model.1.weight` (1, C_k, 1, 1) for the five heads.
"""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.vgg16 import VGG16, VGG16Config, WeightsError, read_weights, torchvision_keys

SHIFT = (-0.030, -0.088, -0.188)
SCALE = (0.458, 0.448, 0.450)
# VGG16 with a one-unit classifier: LPIPS uses the convolutions only
TRUNK = VGG16Config(hidden=1, classes=1, pool=1)


class LPIPS(nnx.Module):
    """`trunk`: a VGG16 whose convolutions give the five stages' activations; `heads`: one (C_k,) channel
    weighting per stage."""

    def __init__(self, rngs: nnx.Rngs):
        self.trunk = VGG16(TRUNK, rngs)
        self.heads = nnx.List([nnx.Param(jnp.ones((stage[-1],))) for stage in TRUNK.widths])

    def stage_features(self, images) -> list:
        """The activations after each stage's last ReLU (NHWC), of images (N, H, W, 3) in [-1, 1]."""
        x = (images.astype(jnp.float32) - jnp.asarray(SHIFT)) / jnp.asarray(SCALE)
        convs, taps = iter(self.trunk.features), []
        for k, stage in enumerate(TRUNK.widths):
            if k:
                x = nnx.max_pool(x, (2, 2), strides=(2, 2), padding="VALID")
            for _ in stage:
                x = jax.nn.relu(next(convs)(x))
            taps.append(x)
        return taps

    def __call__(self, a, b):
        """LPIPS distances (N,) between images a and b (N, H, W, 3) in [-1, 1] (H, W >= 16)."""
        if a.shape != b.shape or a.ndim != 4 or a.shape[-1] != 3:
            raise ShapeError(f"LPIPS: expected two RGB batches (N, H, W, 3) of one shape, got {a.shape} and {b.shape}")
        total = 0.0
        for fa, fb, head in zip(self.stage_features(a), self.stage_features(b), self.heads):
            fa = fa / (jnp.sqrt(jnp.sum(fa**2, axis=-1, keepdims=True)) + 1e-10)
            fb = fb / (jnp.sqrt(jnp.sum(fb**2, axis=-1, keepdims=True)) + 1e-10)
            total = total + jnp.mean(((fa - fb) ** 2) @ head.get_value(), axis=(1, 2))
        return total


def weight_shapes() -> dict[str, tuple[int, ...]]:
    """The .npz keys `load_lpips` reads, with their PyTorch shapes."""
    shapes = {k: s for k, s in torchvision_keys(TRUNK).items() if k.startswith("features.")}
    shapes |= {f"lin{k}.model.1.weight": (1, stage[-1], 1, 1) for k, stage in enumerate(TRUNK.widths)}
    return shapes


def load_lpips(path: str | Path) -> LPIPS:
    """LPIPS with the weights of an .npz written as the module docstring shows; WeightsError naming the file
    when it is missing or unreadable, or a key is missing, unexpected or of the wrong shape."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(
            f"{path}: no such weights file (torchvision's VGG16 convolutions and the lpips v0.1 heads as .npz; "
            "see tmnet_jax/models/lpips.py)"
        )
    arrays = read_weights(path, weight_shapes())
    model = abstract_model(LPIPS)
    model.trunk.classifier = nnx.List([])  # never called
    conv_names = [k[: -len(".weight")] for k in weight_shapes() if k.startswith("features.") and k.endswith("weight")]
    for conv, name in zip(model.trunk.features, conv_names):
        assert conv.bias is not None  # built with use_bias
        conv.kernel.set_value(jnp.asarray(arrays[f"{name}.weight"].transpose(2, 3, 1, 0)))  # OIHW -> HWIO
        conv.bias.set_value(jnp.asarray(arrays[f"{name}.bias"]))
    for k, head in enumerate(model.heads):
        head.set_value(jnp.asarray(arrays[f"lin{k}.model.1.weight"].reshape(-1)))
    return model
