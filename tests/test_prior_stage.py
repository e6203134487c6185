"""PixelSNAIL prior stages on encoded maps: condition order, training, held-out NLL, restore."""

from __future__ import annotations

import numpy as np
import pytest
from micro_config import micro

from tmnet_jax.data.conditions import geometry_descriptor, prior_condition
from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.stages import evaluate_prior
from tmnet_jax.models.texture_vae import texture_features
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.metrics import read_metrics
from tmnet_jax.runs.restore import load_prior, load_texture_vae
from tmnet_jax.runs.sources import PriorSource, prior_sources
from tmnet_jax.sampling.prior import sample
from tmnet_jax.train.encode import encode_dataset
from tmnet_jax.train.mesh import data_mesh
from tmnet_jax.train.pixelsnail import train_prior


def micro_run(steps: int = 4) -> RunConfig:
    """The micro config: 2 TextureVAE steps, `steps` steps per prior logged every step, descriptor conditions."""
    priors = [
        f"{stage}.{k}={v}"
        for stage in ("prior_top_train", "prior_bottom_train")
        for k, v in (("steps", steps), ("log_every", 1), ("checkpoint_every", 2))
    ]
    return micro(
        "texture_train.steps=2",
        "texture_train.checkpoint_every=2",
        "texture_train.log_every=10",
        *priors,
        "prior_optimizer.learning_rate=1e-3",
        "prior_geometry=descriptor",
    )


@pytest.fixture(scope="module")
def encoded_run(encoded_tables_run):
    return encoded_tables_run


@pytest.mark.slow
def test_condition_order_is_geometry_then_seed_texture_as_at_sampling(prepared_tables, encoded_run):
    """The training condition of a non-seed part equals what generation computes from scratch:
    [geometry descriptor, texture features of the seed part's patches encoded by the TextureVAE]."""
    import jax.numpy as jnp

    from tmnet_jax.geometry.box import atlas_to_patches

    source = PriorSource(encoded_run / "encoded", prepared_tables, prepared_tables.split("train"), "top", "others")
    shape, k = source.items[0]
    example = source[0]
    model, _, _ = load_texture_vae(encoded_run)
    seed = atlas_to_patches(prepared_tables.atlas(shape, prepared_tables.parts[0])).astype(np.float32) / 127.5 - 1.0
    seed_texture = np.asarray(texture_features(model.encode(jnp.asarray(seed))))[0]
    with np.load(encoded_run / "encoded" / f"{shape}.npz") as data:
        part = int(data["parts"][k])
    g = prepared_tables.geometry(shape)
    geometry = geometry_descriptor(prepared_tables.normalizer.normalize(g["features"][part]), g["structure"][part])
    expected = prior_condition(geometry, seed_texture)
    np.testing.assert_allclose(example["cond"], expected, rtol=1e-5, atol=1e-5)
    assert example["cond"][: geometry.size].tolist() == pytest.approx(geometry.tolist(), abs=1e-6)  # geometry first
    seed_example = PriorSource(encoded_run / "encoded", prepared_tables, prepared_tables.split("train"), "top", "seed")[
        0
    ]
    assert seed_example["cond"].shape == geometry.shape  # the seed part: geometry only
    bottom = PriorSource(encoded_run / "encoded", prepared_tables, prepared_tables.split("train"), "bottom", "others")[
        0
    ]
    assert bottom["cond"].dtype == np.int32 and bottom["cond"].shape == (
        bottom["codes"].shape[0] // 2,
        bottom["codes"].shape[1] // 2,
    )


@pytest.mark.slow
@pytest.mark.parametrize("level", ["top", "bottom"])
def test_prior_trains_evaluates_restores_and_samples(prepared_tables, encoded_run, level):
    summary = train_prior(micro_run(), prepared_tables, encoded_run, level, "others", mesh=data_mesh(2), progress=False)
    assert summary["trained_steps"] == 4
    stage = encoded_run / f"pixelsnail_{level}_others"
    records = read_metrics(stage / "metrics.jsonl")
    assert [r["step"] for r in records] == [1, 2, 3, 4] and all(np.isfinite(r["bits_per_token"]) for r in records)
    model, config, step = load_prior(encoded_run, level, "others")
    assert step == 4 and model.config.height == (48 if level == "bottom" else 24)
    _, train, test = prior_sources(encoded_run, prepared_tables, level, "others", config=config)
    result = evaluate_prior(model, train, test)
    assert 0 < result["nll_bits_per_token"] < 20 and result["unigram_bits_per_token"] <= np.log2(16) + 1e-6
    cond = test[0]["cond"]
    maps = sample(model, cond, __import__("jax").random.key(0), batch=2)
    assert maps.shape == (2, model.config.height, model.config.width) and int(maps.max()) < 16
    again = train_prior(micro_run(), prepared_tables, encoded_run, level, "others", progress=False)
    assert again["trained_steps"] == 0


@pytest.mark.slow
def test_part_latent_condition_is_latent_then_one_hot_then_seed_texture(prepared_tables, encoded_run, tmp_path):
    from tmnet_jax.fileio import atomic_write_npz

    n = len(prepared_tables.parts)
    latents = {
        name: np.random.default_rng(k).normal(size=(n, 5)).astype(np.float32)
        for k, name in enumerate(prepared_tables.shapes)
    }
    atomic_write_npz(tmp_path / "latents.npz", **latents)
    source = PriorSource(
        encoded_run / "encoded",
        prepared_tables,
        prepared_tables.split("train"),
        "top",
        "others",
        "part_latent",
        tmp_path / "latents.npz",
    )
    name, k = source.items[0]
    data = np.load(encoded_run / "encoded" / f"{name}.npz")
    part = int(data["parts"][k])
    cond = source[0]["cond"]
    np.testing.assert_array_equal(cond[:5], latents[name][part])
    np.testing.assert_array_equal(cond[5 : 5 + n], np.eye(n)[part])
    np.testing.assert_array_equal(cond[5 + n :], data["texture_features"][list(data["parts"]).index(0)])
    with pytest.raises(TmnetError, match="train the PartVAEs first"):
        PriorSource(
            encoded_run / "encoded",
            prepared_tables,
            prepared_tables.split("train"),
            "top",
            "seed",
            "part_latent",
            tmp_path / "missing.npz",
        )


def test_prior_without_encoded_maps_is_a_clear_error(prepared_tables, tmp_path):
    with pytest.raises(TmnetError, match="run `tmnet encode"):
        train_prior(micro_run(), prepared_tables, tmp_path, "top", "seed", progress=False)


@pytest.mark.slow
def test_encode_with_local_vgg16_weights_writes_its_logits(prepared_tables, encoded_run, tmp_path):
    """`--vgg16 FILE`: texture features are 6 x classes VGG16 logits (a narrow random-weights file here)."""
    from tmnet_jax.models import vgg16 as V

    narrow = V.VGG16Config(widths=((4,), (4,), (8,), (8,), (8,)), hidden=16, classes=10)
    rng = np.random.default_rng(0)
    path = tmp_path / "vgg.npz"
    np.savez(path, **{k: rng.normal(0, 0.1, s).astype(np.float32) for k, s in V.torchvision_keys(narrow).items()})
    index = encode_dataset(
        encoded_run, prepared_tables, tmp_path / "enc", vgg16=path, vgg16_config=narrow, progress=False
    )
    assert index["texture_features"] == "vgg16" and index["feature_dim"] == 60
    with np.load(tmp_path / "enc" / f"{prepared_tables.shapes[0]}.npz") as data:
        assert data["texture_features"].shape == (len(data["parts"]), 60)


def _plan(**fields):
    from dataclasses import replace

    from tmnet_jax.runs.priors import PriorPlan

    return PriorPlan.of(replace(RunConfig(), category="table", **fields))


def test_the_prior_plan_follows_the_ablation_switches():
    from tmnet_jax.runs.config import ConfigError, override

    shared = _plan()
    assert shared.keys == ("seed", "others") and shared.seed_name == "surface" and shared.members("seed") == {0}
    assert shared.order() == [("top", "seed"), ("bottom", "seed"), ("top", "others"), ("bottom", "others")]
    per_part = _plan(seed_part="left_leg1", others_priors="per_part")
    assert per_part.seed == 1 and per_part.keys[:3] == ("seed", "surface", "left_leg2")
    assert per_part.members("surface") == {0} and per_part.key_of(1) == "seed" and len(per_part.keys) == 9
    assert _plan(seed_texture_condition=False).conditioned_on_seed("others") is False
    with pytest.raises(ConfigError, match="seed_part: 'wing' is not a table part"):
        override(RunConfig(category="table"), ["seed_part=wing"])
    with pytest.raises(ConfigError, match="others_priors: must be one of shared, per_part"):
        override(RunConfig(), ["others_priors=each"])


@pytest.mark.slow
def test_seed_part_and_seed_texture_switches_change_what_the_priors_train_on(prepared_tables, encoded_run):
    """Fig 19 (seed part) and Fig 21 (no seed-texture condition) as the sources the priors train on."""
    enc, train = encoded_run / "encoded", prepared_tables.split("train")
    leg = prepared_tables.parts.index("left_leg1")
    seed = PriorSource(enc, prepared_tables, train, "top", "seed", plan=_plan(seed_part="left_leg1"))
    parts = {int(np.load(enc / f"{n}.npz")["parts"][k]) for n, k in seed.items}
    assert parts == {leg}
    default = PriorSource(enc, prepared_tables, train, "top", "others")
    others = PriorSource(enc, prepared_tables, train, "top", "others", plan=_plan(seed_part="left_leg1"))
    name, k = others.items[0]
    data = np.load(enc / f"{name}.npz")
    assert int(data["parts"][k]) != leg
    feature_dim = data["texture_features"].shape[1]
    np.testing.assert_array_equal(
        others[0]["cond"][-feature_dim:], data["texture_features"][list(data["parts"]).index(leg)]
    )
    blind = PriorSource(enc, prepared_tables, train, "top", "others", plan=_plan(seed_texture_condition=False))
    assert blind[0]["cond"].shape[0] == default[0]["cond"].shape[0] - feature_dim
    np.testing.assert_array_equal(blind[0]["cond"], default[0]["cond"][:-feature_dim])
    per_part = PriorSource(
        enc, prepared_tables, train, "top", "surface", plan=_plan(seed_part="left_leg1", others_priors="per_part")
    )
    assert {int(np.load(enc / f"{n}.npz")["parts"][k]) for n, k in per_part.items} == {0}
    # and a prior trained without the seed texture has the smaller condition
    from dataclasses import replace

    config = replace(micro_run(2), seed_texture_condition=False)
    train_prior(config, prepared_tables, encoded_run / "blind", "top", "others", encoded=enc, progress=False)
    _, resolved, _ = load_prior(encoded_run / "blind", "top", "others")
    assert resolved.prior_top.cond_dim == blind[0]["cond"].shape[0] and resolved.seed_texture_condition is False


@pytest.mark.slow
def test_per_part_priors_train_one_pair_per_part_and_sample_a_shape(prepared_tables, encoded_run, tmp_path):
    """others_priors=per_part: a top and bottom prior per non-seed part (here the seed's, one leg's, and a leg no
    training table has, which is skipped), and a shape sampled with them, its parts without a trained prior
    taking the seed's texture."""
    import shutil
    from dataclasses import replace

    import jax

    from tmnet_jax.pipeline.stages import StageContext, prior_specs, run_stages
    from tmnet_jax.runs.priors import PriorPlan
    from tmnet_jax.sampling.textures import TextureModel, geometry_vectors

    run = tmp_path / "run"
    run.mkdir()
    for name in ("texture_vae", "encoded"):
        shutil.copytree(encoded_run / name, run / name)
    config = replace(micro_run(2), others_priors="per_part")
    plan = PriorPlan.of(config)
    present = set()
    for name in prepared_tables.split("train"):
        present |= {prepared_tables.parts[p] for p in np.flatnonzero(prepared_tables.geometry(name)["exists"])}
    absent = sorted(set(plan.keys) - present - {"seed"})
    assert absent, "the fixture's tables all have every leg"
    keys = ("seed", "left_leg1", absent[0])
    specs = [s for s in prior_specs(config) if s.name.split("_", 2)[2] in keys]
    assert len(specs) == 6
    results = run_stages(specs, StageContext(config, prepared_tables, run, progress=False))
    assert {s for s, r in results.items() if s != "seconds" and "skipped" in r} == {
        f"pixelsnail_top_{absent[0]}",
        f"pixelsnail_bottom_{absent[0]}",
    }
    textures = TextureModel.load(run)
    assert set(textures.priors) == {(level, k) for k in keys[:2] for level in ("top", "bottom")}
    g = prepared_tables.geometry(prepared_tables.split("train")[0])
    features = prepared_tables.normalizer.normalize(g["features"]).astype(np.float32)
    vectors = geometry_vectors("descriptor", g["exists"].astype(bool), None, features, g["structure"])
    leg = prepared_tables.parts.index("left_leg1")
    shared = {p: plan.seed for p in vectors if p != plan.seed and not textures.has_prior(p)}
    assert leg in vectors and leg not in shared and shared
    with pytest.raises(TmnetError, match="no trained prior"):
        textures.sample_shape(vectors, jax.random.key(0))
    drawn = textures.sample_shape(vectors, jax.random.key(0), shared=shared)
    assert set(drawn) == set(vectors) and drawn[leg]["patches"].shape[0] == 6
