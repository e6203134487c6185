"""VGG16 (torchvision's `vgg16` layout) as a Flax NNX module, and a loader for its
ImageNet weights from a local .npz file (docs/models.md#seed-texture-features).

Layout (configuration "D"): 13 3x3 convolutions (padding 1) with ReLU in five stages
[64, 64 | 128, 128 | 256, 256, 256 | 512, 512, 512 | 512, 512, 512], each stage ended
by a 2x2 max pool (stride 2); an adaptive average pool to 7 x 7; the classifier
25088 -> 4096 -> 4096 -> 1000 with ReLU. Inference only: torchvision's two
Dropout(0.5) layers are the identity in eval mode and are left out. The stage widths,
hidden size and class count are config values (narrow variants for tests); the
defaults have torchvision's 138,357,544 parameters.

Inputs are NHWC RGB in [0, 1]; the module normalises them with the ImageNet mean
(0.485, 0.456, 0.406) and std (0.229, 0.224, 0.225). Any size >= 32 x 32 (one texel
left after the five pools) works; `resize=True` first resizes bilinearly to 224 x 224
(`jax.image.resize`, antialiased when shrinking), as the authors do with the patches.

Weights: no weights are downloaded. On a machine that has torch, convert torchvision's
ImageNet weights once, then copy the file here and pass it to `load_vgg16`:

    import torch, torchvision, numpy as np
    path = "vgg16_imagenet.npz"
    sd = torchvision.models.vgg16(weights="IMAGENET1K_V1").state_dict()
    np.savez(path, **{k: v.numpy() for k, v in sd.items()})
    print(f"wrote {path}: {len(sd)} arrays")

The file's keys are torchvision's state_dict names (features.0.weight (64, 3, 3, 3)
OIHW, features.0.bias, ..., classifier.0.weight (4096, 25088), classifier.3.*,
classifier.6.*). The loader transposes convolutions OIHW -> HWIO and linear weights
(out, in) -> (in, out), and permutes the columns of classifier.0.weight: torchvision
flattens the pooled 512 x 7 x 7 NCHW tensor channel-major (column c*49 + h*7 + w),
this module flattens NHWC (h*7*512 + w*512 + c).
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.models.abstract import abstract_model

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
INPUT_SIZE = 224  # the authors resize patches to this before VGG16


class WeightsError(TmnetError, ValueError):
    """A weights file that is missing, unreadable, or lacks a key or has one of the wrong shape."""


@dataclass(frozen=True)
class VGG16Config:
    """Sizes of the VGG16.

    widths: output channels of the 3x3 convolutions, one tuple per stage (each stage
        ends with a 2x2 max pool); torchvision's configuration "D" by default.
    hidden: width of the two hidden classifier layers (4096).
    classes: logits (1000 ImageNet classes).
    pool: side of the adaptive average pool before the classifier (7).
    """

    widths: tuple[tuple[int, ...], ...] = ((64, 64), (128, 128), (256, 256, 256), (512, 512, 512), (512, 512, 512))
    hidden: int = 4096
    classes: int = 1000
    pool: int = 7

    @property
    def min_size(self) -> int:
        """Smallest input side: one texel left after the max pools."""
        return 2 ** len(self.widths)

    @property
    def flat(self) -> int:
        """Input size of the classifier: channels x pool x pool."""
        return self.widths[-1][-1] * self.pool * self.pool


# torchvision's init: kaiming_normal_(fan_out, relu) for convs, N(0, 0.01) for linears,
# zero biases (only used without a weights file: the tests and nnx.eval_shape).
_CONV_INIT = nnx.initializers.variance_scaling(2.0, "fan_out", "normal")
_LINEAR_INIT = nnx.initializers.normal(0.01)
_ZEROS = nnx.initializers.zeros_init()


def _pool_matrix(size: int, out: int) -> np.ndarray:
    """(out, size) averaging matrix of torch's AdaptiveAvgPool over one axis:
    bin i averages [floor(i * size / out), ceil((i + 1) * size / out))."""
    m = np.zeros((out, size), np.float32)
    for i in range(out):
        start, end = (i * size) // out, -((-(i + 1) * size) // out)
        m[i, start:end] = 1.0 / (end - start)
    return m


def adaptive_avg_pool(x, out: int):
    """torch's AdaptiveAvgPool2d((out, out)) on NHWC x (N, H, W, C) -> (N, out, out, C)."""
    ph = jnp.asarray(_pool_matrix(x.shape[1], out))
    pw = jnp.asarray(_pool_matrix(x.shape[2], out))
    return jnp.einsum("ih,nhwc,jw->nijc", ph, x, pw, precision=jax.lax.Precision.HIGHEST)


class VGG16(nnx.Module):
    """VGG16 on NHWC RGB images in [0, 1]: `features` (the 3x3 convs, in order) and
    `classifier` (three linear layers), as torchvision's module lists."""

    def __init__(self, config: VGG16Config, rngs: nnx.Rngs):
        self.config = config
        chans = [3] + [w for stage in config.widths for w in stage]
        self.features = nnx.List(
            [
                nnx.Conv(a, b, (3, 3), padding=1, kernel_init=_CONV_INIT, bias_init=_ZEROS, rngs=rngs)
                for a, b in zip(chans[:-1], chans[1:])
            ]
        )
        dims = (config.flat, config.hidden, config.hidden, config.classes)
        self.classifier = nnx.List(
            [
                nnx.Linear(a, b, kernel_init=_LINEAR_INIT, bias_init=_ZEROS, rngs=rngs)
                for a, b in zip(dims[:-1], dims[1:])
            ]
        )

    def __call__(self, images, resize: bool = False, features: bool = False):
        """images (N, H, W, 3) in [0, 1] -> logits (N, classes); with `features`, also
        the adaptive-average-pooled conv features (N, pool, pool, C_last) (NHWC).
        resize: resize to 224 x 224 first (bilinear); else H, W must be >= 32."""
        c = self.config
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ShapeError(f"VGG16: expected RGB images (N, H, W, 3), got shape {tuple(images.shape)}")
        x = images.astype(jnp.float32)
        if resize:
            x = jax.image.resize(x, (x.shape[0], INPUT_SIZE, INPUT_SIZE, 3), method="bilinear")
        if min(x.shape[1], x.shape[2]) < c.min_size:
            raise ShapeError(
                f"VGG16: images of {x.shape[1]} x {x.shape[2]} are smaller than {c.min_size} x {c.min_size} (pass "
                "resize=True)"
            )
        x = (x - jnp.asarray(IMAGENET_MEAN)) / jnp.asarray(IMAGENET_STD)
        convs = iter(self.features)
        for stage in c.widths:
            for _ in stage:
                x = jax.nn.relu(next(convs)(x))
            x = nnx.max_pool(x, (2, 2), strides=(2, 2), padding="VALID")
        pooled = adaptive_avg_pool(x, c.pool)
        h = pooled.reshape(pooled.shape[0], -1)
        for k, layer in enumerate(self.classifier):
            h = layer(h)
            if k < len(self.classifier) - 1:
                h = jax.nn.relu(h)
        return (h, pooled) if features else h


def torchvision_keys(config: VGG16Config = VGG16Config()) -> dict[str, tuple[int, ...]]:
    """torchvision's state_dict names and shapes for `config`, in module order.

    features.{i}: torchvision's `features` Sequential counts Conv, ReLU (two slots per
    conv) and MaxPool (one slot per stage): convs at 0, 2, 5, 7, 10, ... for "D".
    """
    keys: dict[str, tuple[int, ...]] = {}
    slot, cin = 0, 3
    for stage in config.widths:
        for cout in stage:
            keys[f"features.{slot}.weight"] = (cout, cin, 3, 3)
            keys[f"features.{slot}.bias"] = (cout,)
            slot, cin = slot + 2, cout
        slot += 1
    dims = (config.flat, config.hidden, config.hidden, config.classes)
    for j, (a, b) in enumerate(zip(dims[:-1], dims[1:])):
        keys[f"classifier.{3 * j}.weight"] = (b, a)
        keys[f"classifier.{3 * j}.bias"] = (b,)
    return keys


def read_weights(path: Path, expected: dict[str, tuple[int, ...]]) -> dict[str, np.ndarray]:
    """The arrays of `expected` from an .npz, checked for presence, shape and numeric dtype."""
    if not path.is_file():
        raise WeightsError(
            f"{path}: no such weights file (convert torchvision's weights; see tmnet_jax/models/vgg16.py)"
        )
    try:
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
            for key in expected:
                if key not in names:
                    raise WeightsError(
                        f"{path}: missing key {key!r} (not a torchvision vgg16 state_dict of this config?)"
                    )
            extra = sorted(names - set(expected))
            if extra:
                raise WeightsError(
                    f"{path}: unexpected key {extra[0]!r} ({len(extra)} in all; not a torchvision vgg16 state_dict?)"
                )
            arrays = {}
            for key, shape in expected.items():
                a = data[key]
                if tuple(a.shape) != shape:
                    raise WeightsError(f"{path}: key {key!r} has shape {tuple(a.shape)}, expected {shape}")
                if not np.issubdtype(a.dtype, np.floating):
                    raise WeightsError(f"{path}: key {key!r} has dtype {a.dtype}, expected floating point")
                arrays[key] = a.astype(np.float32)
            return arrays
    except WeightsError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise WeightsError(f"{path}: cannot read weights ({exc})") from None


def load_vgg16(path: str | Path, config: VGG16Config = VGG16Config()) -> VGG16:
    """A VGG16 of `config` with the weights of a torchvision state_dict saved as .npz
    (see the module docstring). WeightsError naming the file (and key) when the file is
    missing or unreadable, a key is missing or unexpected, or an array has the wrong shape."""
    path = Path(path)
    arrays = read_weights(path, torchvision_keys(config))
    model = abstract_model(lambda rngs: VGG16(config, rngs))  # no random init of 138 M parameters
    names = list(torchvision_keys(config))
    conv_names = [n[: -len(".weight")] for n in names if n.startswith("features.") and n.endswith(".weight")]
    for conv, name in zip(model.features, conv_names):
        assert conv.bias is not None  # built with use_bias
        conv.kernel.set_value(jnp.asarray(arrays[f"{name}.weight"].transpose(2, 3, 1, 0)))  # OIHW -> HWIO
        conv.bias.set_value(jnp.asarray(arrays[f"{name}.bias"]))
    for j, layer in enumerate(model.classifier):
        w = arrays[f"classifier.{3 * j}.weight"]
        if j == 0:  # columns c*P*P + h*P + w -> h*P*C + w*C + c
            c, p = config.widths[-1][-1], config.pool
            w = w.reshape(w.shape[0], c, p, p).transpose(0, 2, 3, 1).reshape(w.shape[0], -1)
        assert layer.bias is not None  # built with use_bias
        layer.kernel.set_value(jnp.asarray(w.T))
        layer.bias.set_value(jnp.asarray(arrays[f"classifier.{3 * j}.bias"]))
    return model


def count_params(model: nnx.Module) -> int:
    """Number of parameters (works on nnx.eval_shape models too)."""
    return int(sum(np.prod(x.shape) for x in jax.tree_util.tree_leaves(nnx.state(model, nnx.Param))))
