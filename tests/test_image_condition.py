"""Image-guided texturing, micro size: part crops, the guide renders stage (resume, damaged files), the image-guided
top priors (learned encoder through the shared loop on 4 simulated devices), sampling with and without a guide."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from micro_config import micro

from tmnet_jax.data.image_condition import (
    ImageConditionConfig,
    blank_crops,
    crops_to_rgb,
    part_crops,
    read_guides,
    write_guides,
)
from tmnet_jax.geometry.render import Camera
from tmnet_jax.models.image_prior import ImageEncoder, ImagePrior, prior_nll
from tmnet_jax.runs.config import ConfigError

GUIDED = (
    "image_condition.enabled=true",
    "image_condition.views=2",
    "image_condition.size=32",
    "image_condition.crop=16",
    "image_condition.encoder_channels=4,8",
    "image_condition.feature_dim=4",
)


def test_part_crop_is_the_masked_square_around_the_part():
    image = np.full((20, 30, 3), 255, np.uint8)
    image[4:8, 10:18] = (255, 0, 0)  # part 1: a 4 x 8 red rectangle
    ids = np.full((20, 30), -1, np.int16)
    ids[4:8, 10:18] = 1
    crops = part_crops(image, ids, 3, 8)
    assert crops.shape == (3, 8, 8, 4) and crops.dtype == np.float32
    assert not crops[0].any() and not crops[2].any()  # parts the image does not show: zeros
    mask = crops[1, ..., 3]
    # the square's side is ceil(8 * 1.2) = 10 px around the rectangle's centre, shrunk to 8 by area averaging:
    # the 4 x 8 mask keeps its share of the square, 32 / 100 of the 64 texels
    assert mask.sum() == pytest.approx(32 / 100 * 64, rel=1e-4)
    assert mask[:, 1:-1].max(0).min() == pytest.approx(1.0) and mask[0].max() == 0.0
    red = crops[1][mask > 0.99]
    np.testing.assert_allclose(red[:, :3], np.tile([1.0, -1.0, -1.0], (len(red), 1)), atol=1e-5)
    np.testing.assert_allclose(crops_to_rgb(crops[1:2])[0][mask > 0.99], np.tile([1.0, 0.0, 0.0], (len(red), 1)))
    assert not blank_crops(3, 8).any()


def test_part_crop_of_a_part_at_the_border_is_padded():
    image = np.zeros((10, 10, 3), np.uint8)
    ids = np.full((10, 10), -1, np.int16)
    ids[0:3, 0:10] = 0  # wider than tall, at the top edge: the square leaves the image
    crop = part_crops(image, ids, 1, 12)[0]
    assert crop[..., 3].max() == pytest.approx(1.0) and crop[0, :, 3].max() == 0.0  # rows above the image: zeros


def test_guide_file_is_not_trusted_when_damaged_or_made_otherwise(tmp_path):
    settings = ImageConditionConfig().render_settings()
    cameras = [Camera((0, 0, 3), (0, 0, 0)), Camera((3, 0, 0), (0, 0, 0))]
    path = tmp_path / "a.npz"
    write_guides(path, np.zeros((2, 16, 16, 3), np.uint8), np.zeros((2, 16, 16), np.int16), cameras, settings)
    data = read_guides(path, settings)
    assert data is not None and data["cameras"].shape == (2, 10)
    assert read_guides(path, settings | {"views": 3}) is None  # other settings: render again
    path.write_bytes(path.read_bytes()[:100])  # truncated
    assert read_guides(path, settings) is None
    assert read_guides(tmp_path / "missing.npz") is None


def test_image_prior_condition_appends_the_encoder_features():
    from flax import nnx

    from tmnet_jax.models.pixelsnail import PixelSNAIL, PixelSNAILConfig

    c = PixelSNAILConfig(
        height=4,
        width=4,
        n_codes=5,
        channel=8,
        n_block=1,
        n_res_block=1,
        res_channel=8,
        attention=False,
        cond_dim=3 + 4,
        cond_hidden=(8,),
    )
    model = ImagePrior(PixelSNAIL(c, nnx.Rngs(0)), ImageEncoder((4, 8), 4, nnx.Rngs(1)))
    crops = np.random.default_rng(0).normal(size=(2, 16, 16, 4)).astype(np.float32)
    cond = model.condition(np.ones((2, 3)), crops)
    assert cond.shape == (2, 7)
    np.testing.assert_allclose(cond[:, 3:], model.encoder(crops), rtol=1e-6)
    codes = np.zeros((2, 4, 4), np.int32)
    nll = prior_nll(model, {"codes": codes, "cond": np.ones((2, 3)), "image": crops})
    assert nll.shape == (2, 4, 4) and np.isfinite(nll).all()
    other = prior_nll(model, {"codes": codes, "cond": np.ones((2, 3)), "image": np.zeros_like(crops)})
    assert not np.allclose(nll, other)  # the image reaches the likelihood


def test_config_checks_the_image_condition():
    assert micro(*GUIDED).image_condition.enabled
    with pytest.raises(ConfigError, match="image_condition.features"):
        micro("image_condition.features=clip")
    with pytest.raises(ConfigError, match="distance_jitter"):
        micro("image_condition.enabled=true", "image_condition.distance_jitter=5")


@pytest.fixture(scope="module")
def guided_run(prepared_tables, encoded_tables_run, tmp_path_factory):
    """A micro run with image-guided priors: the shared TextureVAE and index maps, the guide renders, the four
    priors (the top seed prior evaluated on the held-out split)."""
    import shutil

    from tmnet_jax.pipeline.stages import IMAGE_CONDITION, StageContext, prior_specs, run_stages

    config = micro(
        *GUIDED,
        "texture_train.steps=2",
        "texture_train.checkpoint_every=2",
        "texture_train.log_every=10",
        "prior_geometry=descriptor",
    )
    run = tmp_path_factory.mktemp("guided")
    for folder in ("texture_vae", "encoded"):
        shutil.copytree(encoded_tables_run / folder, run / folder)
    ctx = StageContext(config, prepared_tables, run, progress=False)
    top_seed, *others = prior_specs(config)
    results = run_stages([IMAGE_CONDITION, top_seed], ctx)
    return run, config, results | run_stages(others, ctx, evaluate=False)


@pytest.mark.slow
def test_guide_stage_renders_every_shape_and_resumes(prepared_tables, guided_run):
    from tmnet_jax.train.image_condition import render_image_conditions

    run, config, results = guided_run
    summary = results["image_condition"]
    shapes = prepared_tables.split("train") + prepared_tables.split("test")
    assert summary["shapes"] == len(shapes) and summary["rendered"] == len(shapes) and not summary["skipped"]
    data = read_guides(run / "image_condition" / f"{shapes[0]}.npz", config.image_condition.render_settings())
    assert data["images"].shape == (2, 32, 32, 3) and data["part_ids"].shape == (2, 32, 32)
    present = set(np.flatnonzero(prepared_tables.geometry(shapes[0])["exists"]).tolist())
    seen = set(np.unique(data["part_ids"]).tolist()) - {-1}
    assert seen and seen <= present  # masks name only the shape's own parts
    assert ((data["part_ids"] >= 0) == (data["images"].min(-1) < 250)).mean() > 0.95  # masks match the render
    # a damaged file is rendered again, the others kept, and the result is the same file content
    damaged = run / "image_condition" / f"{shapes[1]}.npz"
    before = read_guides(damaged)["images"].copy()
    damaged.write_bytes(b"not a zip")
    again = render_image_conditions(config, prepared_tables, run, progress=False)
    assert again["rendered"] == 1 and again["kept"] == len(shapes) - 1
    np.testing.assert_array_equal(read_guides(damaged)["images"], before)
    index = json.loads((run / "image_condition" / "index.json").read_text())
    assert index["settings"] == config.image_condition.render_settings()


@pytest.mark.slow
def test_image_guided_priors_train_evaluate_and_sample(prepared_tables, guided_run):
    from tmnet_jax.runs.restore import load_prior
    from tmnet_jax.sampling.textures import TextureModel

    run, config, results = guided_run
    top = results["pixelsnail_top_seed"]
    assert top["trained_steps"] == 4 and np.isfinite(top["final"]["loss"])
    model, resolved, _ = load_prior(run, "top", "seed")
    assert isinstance(model, ImagePrior) and model.encoder is not None
    n = len(prepared_tables.parts)
    assert resolved.prior_top.cond_dim == 18 + 2 * n + 9 + 4  # descriptor (ACAP statistics, structure row) + image
    assert "eval" in results["pixelsnail_top_seed"]
    assert not isinstance(load_prior(run, "bottom", "seed")[0], ImagePrior)
    textures = TextureModel.load(run)
    assert textures.image_guided
    shape = prepared_tables.split("test")[0]
    g = prepared_tables.geometry(shape)
    from tmnet_jax.sampling.textures import geometry_vectors

    vectors = geometry_vectors(
        "descriptor",
        g["exists"],
        features=prepared_tables.normalizer.normalize(g["features"]),
        structure=g["structure"],
    )
    data = read_guides(run / "image_condition" / f"{shape}.npz")
    crops = part_crops(data["images"][0], data["part_ids"][0], len(prepared_tables.parts), 16)
    key = jax.random.key(3)
    guided = textures.sample_shape(vectors, key, images=textures.image_inputs(crops))
    again = textures.sample_shape(vectors, key, images=textures.image_inputs(crops))
    unguided = textures.sample_shape(vectors, key)
    for p in guided:
        np.testing.assert_array_equal(guided[p]["top"], again[p]["top"])  # a function of (key, geometry, image)
    assert any(not np.array_equal(guided[p]["top"], unguided[p]["top"]) for p in guided)
