"""Training loaders: deterministic seeded shuffles, exact resume, per-host shards, sharded placement."""

import jax
import numpy as np
import pytest
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from tmnet_jax.data.dataset import DatasetError
from tmnet_jax.data.loaders import (
    Loader,
    LoaderConfig,
    PartFeatureSource,
    StructureSource,
    TexturePatchSource,
    to_global,
)


def _key(features):
    """A fingerprint of one example's features (2168, 9)."""
    return tuple(np.round(features[:4].ravel(), 5))


def _take(loader, n):
    """Keys of the examples of the next n batches of batch size 1."""
    return [_key(next(loader)["features"][0]) for _ in range(n)]


def test_sources_read_normalised_examples(prepared_tables):
    feats = PartFeatureSource(prepared_tables)
    assert len(feats) >= 10
    ex = feats[0]
    assert ex["features"].shape == (2168, 9) and ex["features"].dtype == np.float32
    assert ex["features"].min() >= -0.95 - 1e-5 and ex["features"].max() <= 0.95 + 1e-5
    legs = PartFeatureSource(prepared_tables, parts=["left_leg1"])
    assert {int(legs[i]["part"]) for i in range(len(legs))} == {1}
    patches = TexturePatchSource(prepared_tables)[0]["patches"]
    assert patches.shape == (6, 32, 32, 4) and -1.0 <= patches.min() and patches.max() <= 1.0
    structure = StructureSource(prepared_tables)[0]
    assert structure["structure"].shape == (9, 27) and structure["exists"][0] == 1.0


@pytest.mark.slow
def test_seeded_order_changes_per_epoch_and_is_reproducible(prepared_tables):
    source = PartFeatureSource(prepared_tables)
    n = len(source)
    a = Loader(source, LoaderConfig(batch_size=1, seed=3), 0, 1)
    b = Loader(source, LoaderConfig(batch_size=1, seed=3), 0, 1)
    epoch1, epoch2 = _take(a, n), _take(a, n)
    assert epoch1 == _take(b, n)
    assert a.epoch == pytest.approx(2.0)
    # every epoch is a permutation of all examples, in a new order
    everything = sorted(_key(source[i]["features"]) for i in range(n))
    assert sorted(epoch1) == everything == sorted(epoch2) and epoch1 != epoch2
    firsts = {_take(Loader(source, LoaderConfig(batch_size=1, seed=s), 0, 1), 1)[0] for s in range(4)}
    assert len(firsts) > 1  # different seeds, different orders


def test_exact_resume(prepared_tables):
    source = TexturePatchSource(prepared_tables)
    config = LoaderConfig(batch_size=2, seed=7)
    loader = Loader(source, config, 0, 1)
    for _ in range(5):
        next(loader)
    state = loader.state()
    expected = [next(loader)["patches"] for _ in range(3)]
    resumed = Loader(source, config, 0, 1)
    resumed.restore(state)
    assert resumed.position == 5
    for want in expected:
        np.testing.assert_array_equal(next(resumed)["patches"], want)
    with pytest.raises(DatasetError, match="does not match"):
        Loader(source, LoaderConfig(batch_size=2, seed=8), 0, 1).restore(state)


class _Indices:
    """A source whose examples are their own indices."""

    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return {"i": np.int64(i)}


def test_hosts_get_disjoint_shares_covering_the_data():
    source = _Indices(23)
    shares = []
    for host in range(2):
        loader = Loader(source, LoaderConfig(batch_size=2, seed=1), host, 2)
        assert loader.local_batch == 1
        shares.append({int(next(loader)["i"][0]) for _ in range(loader.examples_per_epoch)})
    assert not shares[0] & shares[1]
    assert shares[0] | shares[1] == set(range(23))
    with pytest.raises(DatasetError, match="divisible"):
        Loader(source, LoaderConfig(batch_size=3), 0, 2)


def test_batches_are_sharded_over_the_mesh(prepared_tables):
    assert jax.device_count() == 4
    mesh = jax.make_mesh((4,), ("data",))
    sharding = NamedSharding(mesh, P("data"))
    loader = Loader(
        PartFeatureSource(prepared_tables), LoaderConfig(batch_size=8, seed=0)
    )  # one process: local = global
    batch = to_global(next(loader), sharding)
    features = batch["features"]
    assert features.shape == (8, 2168, 9) and features.sharding == sharding
    assert [s.data.shape for s in features.addressable_shards] == [(2, 2168, 9)] * 4


def test_structure_with_part_latents(prepared_tables, tmp_path):
    shapes = prepared_tables.split("train")
    latents = {s: np.full((9, 4), float(k), np.float32) for k, s in enumerate(shapes)}
    np.savez(tmp_path / "latents.npz", **latents)
    source = StructureSource(prepared_tables, "train", latents=tmp_path / "latents.npz")
    ex = source[1]
    assert ex["latents"].shape == (9, 4)
    np.testing.assert_array_equal(ex["latents"][ex["exists"] == 1], 1.0)
    np.testing.assert_array_equal(ex["latents"][ex["exists"] == 0], 0.0)  # absent parts carry no latent
    np.savez(tmp_path / "partial.npz", **{shapes[0]: latents[shapes[0]]})
    with pytest.raises(DatasetError, match="no part latents"):
        StructureSource(prepared_tables, "train", latents=tmp_path / "partial.npz")


def test_index_map_source(tmp_path):
    from tmnet_jax.runs.sources import IndexMapSource

    rng = np.random.default_rng(0)
    for k in range(3):
        np.savez(
            tmp_path / f"shape_{k}.npz",
            parts=np.array([0, 1, 5]),
            top=rng.integers(0, 256, (3, 96, 16)),
            bottom=rng.integers(0, 256, (3, 192, 32)),
        )
    all_parts = IndexMapSource(tmp_path)
    assert len(all_parts) == 9
    ex = all_parts[4]
    assert ex["top"].shape == (96, 16) and ex["bottom"].shape == (192, 32)
    seed_only = IndexMapSource(tmp_path, parts=[0])
    assert len(seed_only) == 3 and all(int(seed_only[i]["part"]) == 0 for i in range(3))
    batch = next(Loader(seed_only, LoaderConfig(batch_size=2, seed=0), 0, 1))
    assert batch["top"].shape == (2, 96, 16) and batch["top"].dtype == np.int32
    with pytest.raises(DatasetError, match="tmnet encode"):
        IndexMapSource(tmp_path / "missing")
