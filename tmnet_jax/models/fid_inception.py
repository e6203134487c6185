"""The FID Inception-v3 (pytorch-fid's `InceptionV3`, the TensorFlow 2015-12-05 graph) as a Flax NNX module:
RGB images -> the 2048-d final average-pool features that FID and KID compare.

What it computes, as pytorch-fid does: bilinear resize to 299 x 299 (half-pixel centres, no antialiasing:
torch's `F.interpolate(..., align_corners=False)`), scale [0, 1] -> [-1, 1], then torchvision's Inception-v3
trunk with the FID patches: the average pools inside the A, C and first E blocks leave padding out of their
mean (TensorFlow's pooling), and the last E block pools its fourth branch with a 3 x 3 max pool. Every
convolution is conv (no bias) -> batch norm (eps 1e-3, running statistics) -> ReLU.

Weights: nothing is downloaded. Convert pytorch-fid's weight file once on a machine with torch (the file is
`pt_inception-2015-12-05-6726825d.pth` from pytorch-fid's releases), and pass the .npz to `load_fid_inception`:

    import torch, numpy as np
    sd = torch.load("pt_inception-2015-12-05-6726825d.pth", map_location="cpu")
    np.savez("fid_inception.npz", **{k: v.numpy() for k, v in sd.items() if v.is_floating_point()})

The keys are the state_dict's names (`Conv2d_1a_3x3.conv.weight` OIHW, `Conv2d_1a_3x3.bn.weight`, `.bias`,
`.running_mean`, `.running_var`, ..., `Mixed_7c.branch_pool.bn.running_var`); `fc.*` (the 1008 logits) and
`num_batches_tracked` are ignored. Convolutions are transposed OIHW -> HWIO.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.vgg16 import WeightsError

INPUT_SIZE = 299
FEATURES = 2048


class ConvBN(nnx.Module):
    """torchvision's BasicConv2d: conv without bias, batch norm with running statistics, ReLU."""

    def __init__(self, cin: int, cout: int, kernel, stride=1, padding=0, *, rngs: nnx.Rngs):
        kernel = (kernel, kernel) if isinstance(kernel, int) else tuple(kernel)
        pad = (padding, padding) if isinstance(padding, int) else tuple(padding)
        self.conv = nnx.Conv(
            cin, cout, kernel, strides=stride, padding=[(p, p) for p in pad], use_bias=False, rngs=rngs
        )
        self.bn = nnx.BatchNorm(cout, epsilon=1e-3, use_running_average=True, rngs=rngs)

    def __call__(self, x):
        return jax.nn.relu(self.bn(self.conv(x)))


def _avg_pool_same(x):
    """3 x 3 average pool, stride 1, padding 1, the padding left out of each mean."""
    return nnx.avg_pool(x, (3, 3), strides=(1, 1), padding=((1, 1), (1, 1)), count_include_pad=False)


def _max_pool(x, stride: int = 2, padding: int = 0):
    return nnx.max_pool(x, (3, 3), strides=(stride, stride), padding=((padding, padding), (padding, padding)))


class InceptionA(nnx.Module):
    def __init__(self, cin: int, pool_features: int, *, rngs: nnx.Rngs):
        self.branch1x1 = ConvBN(cin, 64, 1, rngs=rngs)
        self.branch5x5_1 = ConvBN(cin, 48, 1, rngs=rngs)
        self.branch5x5_2 = ConvBN(48, 64, 5, padding=2, rngs=rngs)
        self.branch3x3dbl_1 = ConvBN(cin, 64, 1, rngs=rngs)
        self.branch3x3dbl_2 = ConvBN(64, 96, 3, padding=1, rngs=rngs)
        self.branch3x3dbl_3 = ConvBN(96, 96, 3, padding=1, rngs=rngs)
        self.branch_pool = ConvBN(cin, pool_features, 1, rngs=rngs)

    def __call__(self, x):
        b5 = self.branch5x5_2(self.branch5x5_1(x))
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        return jnp.concatenate([self.branch1x1(x), b5, b3, self.branch_pool(_avg_pool_same(x))], axis=-1)


class InceptionB(nnx.Module):
    def __init__(self, cin: int, *, rngs: nnx.Rngs):
        self.branch3x3 = ConvBN(cin, 384, 3, stride=2, rngs=rngs)
        self.branch3x3dbl_1 = ConvBN(cin, 64, 1, rngs=rngs)
        self.branch3x3dbl_2 = ConvBN(64, 96, 3, padding=1, rngs=rngs)
        self.branch3x3dbl_3 = ConvBN(96, 96, 3, stride=2, rngs=rngs)

    def __call__(self, x):
        b3 = self.branch3x3dbl_3(self.branch3x3dbl_2(self.branch3x3dbl_1(x)))
        return jnp.concatenate([self.branch3x3(x), b3, _max_pool(x)], axis=-1)


class InceptionC(nnx.Module):
    def __init__(self, cin: int, c7: int, *, rngs: nnx.Rngs):
        self.branch1x1 = ConvBN(cin, 192, 1, rngs=rngs)
        self.branch7x7_1 = ConvBN(cin, c7, 1, rngs=rngs)
        self.branch7x7_2 = ConvBN(c7, c7, (1, 7), padding=(0, 3), rngs=rngs)
        self.branch7x7_3 = ConvBN(c7, 192, (7, 1), padding=(3, 0), rngs=rngs)
        self.branch7x7dbl_1 = ConvBN(cin, c7, 1, rngs=rngs)
        self.branch7x7dbl_2 = ConvBN(c7, c7, (7, 1), padding=(3, 0), rngs=rngs)
        self.branch7x7dbl_3 = ConvBN(c7, c7, (1, 7), padding=(0, 3), rngs=rngs)
        self.branch7x7dbl_4 = ConvBN(c7, c7, (7, 1), padding=(3, 0), rngs=rngs)
        self.branch7x7dbl_5 = ConvBN(c7, 192, (1, 7), padding=(0, 3), rngs=rngs)
        self.branch_pool = ConvBN(cin, 192, 1, rngs=rngs)

    def __call__(self, x):
        b7 = self.branch7x7_3(self.branch7x7_2(self.branch7x7_1(x)))
        d = x
        for layer in (self.branch7x7dbl_1, self.branch7x7dbl_2, self.branch7x7dbl_3, self.branch7x7dbl_4):
            d = layer(d)
        d = self.branch7x7dbl_5(d)
        return jnp.concatenate([self.branch1x1(x), b7, d, self.branch_pool(_avg_pool_same(x))], axis=-1)


class InceptionD(nnx.Module):
    def __init__(self, cin: int, *, rngs: nnx.Rngs):
        self.branch3x3_1 = ConvBN(cin, 192, 1, rngs=rngs)
        self.branch3x3_2 = ConvBN(192, 320, 3, stride=2, rngs=rngs)
        self.branch7x7x3_1 = ConvBN(cin, 192, 1, rngs=rngs)
        self.branch7x7x3_2 = ConvBN(192, 192, (1, 7), padding=(0, 3), rngs=rngs)
        self.branch7x7x3_3 = ConvBN(192, 192, (7, 1), padding=(3, 0), rngs=rngs)
        self.branch7x7x3_4 = ConvBN(192, 192, 3, stride=2, rngs=rngs)

    def __call__(self, x):
        b3 = self.branch3x3_2(self.branch3x3_1(x))
        b7 = self.branch7x7x3_4(self.branch7x7x3_3(self.branch7x7x3_2(self.branch7x7x3_1(x))))
        return jnp.concatenate([b3, b7, _max_pool(x)], axis=-1)


class InceptionE(nnx.Module):
    """The E block; `max_pool`: the FID graph's last block pools its fourth branch with a max pool."""

    def __init__(self, cin: int, max_pool: bool, *, rngs: nnx.Rngs):
        self.max_pool = max_pool
        self.branch1x1 = ConvBN(cin, 320, 1, rngs=rngs)
        self.branch3x3_1 = ConvBN(cin, 384, 1, rngs=rngs)
        self.branch3x3_2a = ConvBN(384, 384, (1, 3), padding=(0, 1), rngs=rngs)
        self.branch3x3_2b = ConvBN(384, 384, (3, 1), padding=(1, 0), rngs=rngs)
        self.branch3x3dbl_1 = ConvBN(cin, 448, 1, rngs=rngs)
        self.branch3x3dbl_2 = ConvBN(448, 384, 3, padding=1, rngs=rngs)
        self.branch3x3dbl_3a = ConvBN(384, 384, (1, 3), padding=(0, 1), rngs=rngs)
        self.branch3x3dbl_3b = ConvBN(384, 384, (3, 1), padding=(1, 0), rngs=rngs)
        self.branch_pool = ConvBN(cin, 192, 1, rngs=rngs)

    def __call__(self, x):
        b3 = self.branch3x3_1(x)
        b3 = jnp.concatenate([self.branch3x3_2a(b3), self.branch3x3_2b(b3)], axis=-1)
        d = self.branch3x3dbl_2(self.branch3x3dbl_1(x))
        d = jnp.concatenate([self.branch3x3dbl_3a(d), self.branch3x3dbl_3b(d)], axis=-1)
        pooled = _max_pool(x, stride=1, padding=1) if self.max_pool else _avg_pool_same(x)
        return jnp.concatenate([self.branch1x1(x), b3, d, self.branch_pool(pooled)], axis=-1)


class FIDInception(nnx.Module):
    """pytorch-fid's InceptionV3 up to its final average pool; attribute names are the state_dict's."""

    def __init__(self, rngs: nnx.Rngs):
        self.Conv2d_1a_3x3 = ConvBN(3, 32, 3, stride=2, rngs=rngs)
        self.Conv2d_2a_3x3 = ConvBN(32, 32, 3, rngs=rngs)
        self.Conv2d_2b_3x3 = ConvBN(32, 64, 3, padding=1, rngs=rngs)
        self.Conv2d_3b_1x1 = ConvBN(64, 80, 1, rngs=rngs)
        self.Conv2d_4a_3x3 = ConvBN(80, 192, 3, rngs=rngs)
        self.Mixed_5b = InceptionA(192, 32, rngs=rngs)
        self.Mixed_5c = InceptionA(256, 64, rngs=rngs)
        self.Mixed_5d = InceptionA(288, 64, rngs=rngs)
        self.Mixed_6a = InceptionB(288, rngs=rngs)
        self.Mixed_6b = InceptionC(768, 128, rngs=rngs)
        self.Mixed_6c = InceptionC(768, 160, rngs=rngs)
        self.Mixed_6d = InceptionC(768, 160, rngs=rngs)
        self.Mixed_6e = InceptionC(768, 192, rngs=rngs)
        self.Mixed_7a = InceptionD(768, rngs=rngs)
        self.Mixed_7b = InceptionE(1280, max_pool=False, rngs=rngs)
        self.Mixed_7c = InceptionE(2048, max_pool=True, rngs=rngs)

    def __call__(self, images):
        """images (N, H, W, 3) RGB in [0, 1], any size -> (N, 2048) float32 pool features."""
        if images.ndim != 4 or images.shape[-1] != 3:
            raise ShapeError(f"FID Inception: expected RGB images (N, H, W, 3), got shape {tuple(images.shape)}")
        x = jax.image.resize(
            images.astype(jnp.float32), (images.shape[0], INPUT_SIZE, INPUT_SIZE, 3), "bilinear", antialias=False
        )
        x = 2.0 * x - 1.0
        x = self.Conv2d_2b_3x3(self.Conv2d_2a_3x3(self.Conv2d_1a_3x3(x)))
        x = _max_pool(x)
        x = _max_pool(self.Conv2d_4a_3x3(self.Conv2d_3b_1x1(x)))
        for block in (self.Mixed_5b, self.Mixed_5c, self.Mixed_5d, self.Mixed_6a, self.Mixed_6b, self.Mixed_6c):
            x = block(x)
        for block in (self.Mixed_6d, self.Mixed_6e, self.Mixed_7a, self.Mixed_7b, self.Mixed_7c):
            x = block(x)
        return x.mean(axis=(1, 2))


def _conv_bns(model: FIDInception) -> dict[str, ConvBN]:
    """state_dict prefix ("Mixed_5b.branch1x1") -> its ConvBN, for every convolution of the model."""
    out = {}
    for path, node in nnx.iter_graph(model):
        if isinstance(node, ConvBN):
            out[".".join(str(p) for p in path)] = node
    return out


def state_dict_shapes() -> dict[str, tuple[int, ...]]:
    """The floating-point state_dict entries the model reads (name -> PyTorch shape), without building it."""
    model = abstract_model(FIDInception)
    shapes: dict[str, tuple[int, ...]] = {}
    for prefix, layer in sorted(_conv_bns(model).items()):
        kh, kw, cin, cout = layer.conv.kernel.get_value().shape
        shapes[f"{prefix}.conv.weight"] = (cout, cin, kh, kw)
        for stat in ("weight", "bias", "running_mean", "running_var"):
            shapes[f"{prefix}.bn.{stat}"] = (cout,)
    return shapes


def load_fid_inception(path: str | Path) -> FIDInception:
    """The FID Inception with the weights of a converted pytorch-fid state_dict (see the module docstring).
    WeightsError naming the file when it is missing or unreadable, or a key is missing or of the wrong shape."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(
            f"{path}: no such weights file (convert pytorch-fid's pt_inception-2015-12-05 weights to .npz; "
            "see tmnet_jax/models/fid_inception.py)"
        )
    expected = state_dict_shapes()
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {}
            for key, shape in expected.items():
                if key not in data.files:
                    raise WeightsError(f"{path}: missing key {key!r} (not a pytorch-fid Inception state_dict?)")
                a = data[key]
                if tuple(a.shape) != shape or not np.issubdtype(a.dtype, np.floating):
                    raise WeightsError(f"{path}: key {key!r} is {a.dtype} {tuple(a.shape)}, expected float {shape}")
                arrays[key] = a.astype(np.float32)
    except WeightsError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise WeightsError(f"{path}: cannot read weights ({exc})") from None
    model = abstract_model(FIDInception)
    for prefix, layer in _conv_bns(model).items():
        assert layer.bn.scale is not None and layer.bn.bias is not None  # built with use_scale and use_bias
        layer.conv.kernel.set_value(jnp.asarray(arrays[f"{prefix}.conv.weight"].transpose(2, 3, 1, 0)))
        layer.bn.scale.set_value(jnp.asarray(arrays[f"{prefix}.bn.weight"]))
        layer.bn.bias.set_value(jnp.asarray(arrays[f"{prefix}.bn.bias"]))
        layer.bn.mean.set_value(jnp.asarray(arrays[f"{prefix}.bn.running_mean"]))
        layer.bn.var.set_value(jnp.asarray(arrays[f"{prefix}.bn.running_var"]))
    return model
