"""LPIPS (VGG16, v0.1) against the lpips package on identical seeded random weights.

tests/data/lpips_reference.npz holds only the reference's outputs: the distances `lpips.LPIPS(net="vgg")`
computed (torch CPU, outside the project) for three seeded random image pairs (the third identical) with
weights drawn by `random_weight` below from the recorded seed. The test needs no torch."""

import zlib
from pathlib import Path

import numpy as np
import pytest
from flax import nnx

from tmnet_jax.fileio import read_npz
from tmnet_jax.models.lpips import load_lpips, weight_shapes
from tmnet_jax.models.vgg16 import WeightsError

REFERENCE = Path(__file__).resolve().parent / "data" / "lpips_reference.npz"


def random_weight(name: str, shape: tuple[int, ...], seed: int) -> np.ndarray:
    """A seeded random weight in PyTorch's layout: non-negative heads, He-scaled convolutions."""
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    if name.startswith("lin"):
        return rng.uniform(0.0, 1.0, size=shape).astype(np.float32)
    if name.endswith("weight"):
        return (rng.normal(size=shape) * np.sqrt(2.0 / int(np.prod(shape[1:])))).astype(np.float32)
    return (rng.normal(size=shape) * 0.1).astype(np.float32)


@pytest.fixture(scope="module")
def reference():
    return read_npz(REFERENCE)


def test_weight_names_are_the_lpips_packages(reference):
    assert sorted(weight_shapes()) == reference["names"].tolist()


def test_distances_match_the_lpips_package(reference, tmp_path):
    seed = int(reference["seed"])
    np.savez(tmp_path / "lpips.npz", **{k: random_weight(k, s, seed) for k, s in weight_shapes().items()})
    model = load_lpips(tmp_path / "lpips.npz")
    rng = np.random.default_rng(seed + 1)
    shape = tuple(reference["images_shape"])
    a = (rng.random(shape) * 2 - 1).astype(np.float32)
    b = np.clip(a + rng.normal(scale=0.3, size=a.shape), -1, 1).astype(np.float32)
    b[2] = a[2]
    to_nhwc = (0, 2, 3, 1)
    distances = np.asarray(nnx.jit(lambda m, x, y: m(x, y))(model, a.transpose(to_nhwc), b.transpose(to_nhwc)))
    expected = reference["distances"]
    assert expected[2] == 0.0 and abs(distances[2]) < 1e-9
    np.testing.assert_allclose(distances[:2], expected[:2], rtol=1e-4)


def test_a_missing_weights_file_is_one_line(tmp_path):
    with pytest.raises(WeightsError, match=r"no such weights file .*lpips v0.1 heads"):
        load_lpips(tmp_path / "nothing.npz")


def test_pairwise_lpips_of_renders(tmp_path):
    from tmnet_jax.eval.diversity import pairwise_lpips

    np.savez(tmp_path / "lpips.npz", **{k: random_weight(k, s, 3) for k, s in weight_shapes().items()})
    model = load_lpips(tmp_path / "lpips.npz")
    rng = np.random.default_rng(0)
    views = [rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(2)]
    other = [rng.integers(0, 256, (32, 32, 3), dtype=np.uint8) for _ in range(2)]
    assert pairwise_lpips([views, views], model) < 1e-9
    assert pairwise_lpips([views, other, views], model) > 0.0
    assert pairwise_lpips([views], model) == 0.0


def test_eval_with_a_missing_lpips_file_stops_at_once(prepared_tables, tmp_path, capsys):
    from tmnet_jax.cli import main

    argv = ["eval", "--workdir", str(tmp_path / "run"), "--data", str(prepared_tables.root), "--quiet"]
    assert main([*argv, "--lpips", str(tmp_path / "none.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.npz: no such file (--lpips expects LPIPS v0.1" in err[0]
