"""The FID Inception-v3 against pytorch-fid's InceptionV3 on identical seeded random weights.

tests/data/fid_inception_reference.npz holds only the reference's outputs: the pool features pytorch-fid
computed (torch CPU, outside the project) for two seeded random images with weights drawn by `random_weight`
below from the recorded seed. The test draws the same weights, so it needs no torch."""

import zlib
from pathlib import Path

import numpy as np
import pytest
from flax import nnx

from tmnet_jax.eval.generation import inception_features
from tmnet_jax.fileio import read_npz
from tmnet_jax.models.fid_inception import FEATURES, load_fid_inception, state_dict_shapes
from tmnet_jax.models.vgg16 import WeightsError

REFERENCE = Path(__file__).resolve().parent / "data" / "fid_inception_reference.npz"


def random_weight(name: str, shape: tuple[int, ...], seed: int) -> np.ndarray:
    """A seeded random state_dict entry in PyTorch's layout, at a scale that keeps activations O(1)."""
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    if name.endswith("conv.weight"):
        return (rng.normal(size=shape) * np.sqrt(2.0 / int(np.prod(shape[1:])))).astype(np.float32)
    if name.endswith(("bn.weight", "bn.running_var")):
        return rng.uniform(0.5, 1.5, size=shape).astype(np.float32)
    return (rng.normal(size=shape) * 0.1).astype(np.float32)


@pytest.fixture(scope="module")
def reference():
    return read_npz(REFERENCE)


def test_state_dict_names_are_pytorch_fids(reference):
    shapes = state_dict_shapes()
    assert sorted(shapes) == sorted(reference["names"].tolist())
    assert sum(int(np.prod(s)) for s in shapes.values()) == 21_820_000  # Inception-v3 less its 1008-way fc


@pytest.mark.slow
def test_pool_features_match_pytorch_fid(reference, tmp_path):
    seed = int(reference["seed"])
    weights = tmp_path / "fid_inception.npz"
    np.savez(weights, **{name: random_weight(name, shape, seed) for name, shape in state_dict_shapes().items()})
    model = load_fid_inception(weights)
    images = np.random.default_rng(int(reference["images_seed"])).random(tuple(reference["images_shape"]))
    images = images.astype(np.float32).transpose(0, 2, 3, 1)  # NCHW -> NHWC
    features = np.asarray(nnx.jit(lambda m, x: m(x))(model, images))
    expected = reference["features"]
    assert features.shape == expected.shape == (2, FEATURES)
    error = np.abs(features - expected).max() / np.abs(expected).max()
    assert error < 1e-4, f"max relative difference {error:.2e}"
    # what `tmnet eval` calls: uint8 renders, in batches of 2 with the last one padded
    renders = (images[[0, 1, 0]] * 255).round().astype(np.uint8)
    batched = inception_features(model, list(renders), batch=2)
    direct = np.asarray(nnx.jit(lambda m, x: m(x))(model, renders.astype(np.float32) / 255.0))
    assert batched.shape == (3, FEATURES) and np.allclose(batched, direct, rtol=1e-4, atol=1e-5 * np.abs(direct).max())


def test_a_missing_weights_file_is_one_line(tmp_path):
    with pytest.raises(WeightsError, match=r"no such weights file .*pt_inception-2015-12-05"):
        load_fid_inception(tmp_path / "nothing.npz")
    np.savez(tmp_path / "partial.npz", **{"Conv2d_1a_3x3.conv.weight": np.zeros((32, 3, 3, 3), np.float32)})
    with pytest.raises(WeightsError, match="missing key 'Conv2d_1a_3x3.bn.weight'"):
        load_fid_inception(tmp_path / "partial.npz")
