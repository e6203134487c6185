"""Image-guided texturing, micro size: part crops, the guide renders stage (resume, damaged files), the image-guided
top priors (learned encoder through the shared loop on 4 simulated devices), sampling with and without a guide."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from micro_config import micro

from tmnet_jax.data.conditions import prior_condition
from tmnet_jax.data.image_condition import (
    ImageConditionConfig,
    blank_crops,
    part_crops,
    read_guides,
    write_guides,
)
from tmnet_jax.geometry.cameras import orbit_camera
from tmnet_jax.geometry.crops import crops_to_rgb
from tmnet_jax.geometry.png import save_png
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
        cond_dim=3 + 4 + 7,
        cond_hidden=(8,),
    )
    model = ImagePrior(PixelSNAIL(c, nnx.Rngs(0)), ImageEncoder((4, 8), 4, nnx.Rngs(1)))
    crops = np.random.default_rng(0).normal(size=(2, 16, 16, 4)).astype(np.float32)
    cond = model.condition(np.ones((2, 3)), crops)
    assert cond.shape == (2, 14)
    np.testing.assert_allclose(cond[:, 3:], model.encoder(crops), rtol=1e-6)
    codes = np.zeros((2, 4, 4), np.int32)
    nll = prior_nll(model, {"codes": codes, "cond": np.ones((2, 3)), "image": crops})
    assert nll.shape == (2, 4, 4) and np.isfinite(nll).all()
    other = prior_nll(model, {"codes": codes, "cond": np.ones((2, 3)), "image": np.zeros_like(crops)})
    assert not np.allclose(nll, other)  # the image reaches the likelihood


def test_colour_statistics_of_a_crop_are_its_masked_mean_and_spread():
    from tmnet_jax.models.image_prior import colour_statistics

    image = np.full((10, 10, 3), 255, np.uint8)
    image[2:6, 2:6] = (255, 0, 0)
    image[2:6, 4:6] = (0, 0, 255)  # half red, half blue
    ids = np.full((10, 10), -1, np.int16)
    ids[2:6, 2:6] = 0
    crop = part_crops(image, ids, 2, 5)  # the window around the 4 x 4 part is ceil(4 x 1.2) = 5: no resampling
    stats = np.asarray(colour_statistics(crop))
    np.testing.assert_allclose(stats[0, :3], [0.0, -1.0, 0.0], atol=1e-5)  # mean of (1, -1, -1) and (-1, -1, 1)
    np.testing.assert_allclose(stats[0, 3:6], [1.0, 0.0, 1.0], atol=1e-3)
    assert stats[0, 6] == pytest.approx(16 / 25) and not stats[1].any()  # coverage; an empty crop gives zeros


def test_config_checks_the_image_condition():
    assert micro(*GUIDED).image_condition.enabled
    with pytest.raises(ConfigError, match="image_condition.features"):
        micro("image_condition.features=clip")
    with pytest.raises(ConfigError, match="distance_jitter"):
        micro("image_condition.enabled=true", "image_condition.distance_jitter=5")


@pytest.fixture(scope="module")
def guided_run(prepared_tables, encoded_tables_run, micro_config_file, tmp_path_factory):
    """A whole micro run with image-guided priors through `tmnet train all` (the TextureVAE and its index maps
    copied from the shared micro run): PartVAEs, SP-VAE, the guide renders, the four priors, each evaluated."""
    import shutil

    from tmnet_jax.cli import main

    run = tmp_path_factory.mktemp("guided") / "run"
    run.mkdir()
    for folder in ("texture_vae", "encoded"):
        shutil.copytree(encoded_tables_run / folder, run / folder)
    sets = [*GUIDED, "texture_train.steps=2", "texture_train.checkpoint_every=2", "texture_train.log_every=10"]
    args = ["train", "all", "--config", str(micro_config_file), "--data", str(prepared_tables.root)]
    assert main([*args, "--workdir", str(run), "--quiet", *(a for kv in sets for a in ("--set", kv))]) == 0
    return run, micro(*sets)


@pytest.mark.slow
def test_guide_stage_renders_every_shape_and_resumes(prepared_tables, guided_run, tmp_path):
    import shutil

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.train.image_condition import render_image_conditions

    run, config = guided_run
    summary = json.loads((run / "image_condition" / "index.json").read_text())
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
    # a shape whose ground truth cannot be read is skipped and reported; the others are kept
    raw = tmp_path / "raw"
    shutil.copytree(prepared_tables.raw_folder(), raw)
    bad = shapes[2]
    for mesh in (raw / bad).iterdir():
        mesh.write_text("not a mesh")
    (run / "image_condition" / f"{bad}.npz").unlink()
    broken = Dataset(prepared_tables.root, {**prepared_tables.manifest, "raw": str(raw)})
    result = render_image_conditions(config, broken, run, progress=False)
    assert list(result["skipped"]) == [bad] and str(raw / bad) in result["skipped"][bad]
    assert result["kept"] == len(shapes) - 1 and result["rendered"] == 0
    assert render_image_conditions(config, prepared_tables, run, progress=False)["rendered"] == 1  # back again


@pytest.mark.slow
def test_image_guided_priors_train_evaluate_and_sample(prepared_tables, guided_run):
    from tmnet_jax.runs.metrics import read_metrics
    from tmnet_jax.runs.restore import load_prior
    from tmnet_jax.sampling.textures import TextureModel

    run, config = guided_run
    assert read_metrics(run / "pixelsnail_top_seed" / "metrics.jsonl")[-1]["step"] == 4
    model, resolved, _ = load_prior(run, "top", "seed")
    assert isinstance(model, ImagePrior) and model.encoder is not None
    n = len(prepared_tables.parts)
    assert resolved.prior_top.cond_dim == 8 + n + 4 + 7  # PartVAE latent, part one-hot, image features, colours
    held_out = json.loads((run / "pixelsnail_top_seed" / "eval.json").read_text())
    assert held_out["examples"] % (config.image_condition.views + 1) == 0  # every view and the unguided example
    guided, unguided = held_out["nll_guided_bits_per_token"], held_out["nll_unguided_bits_per_token"]
    views = config.image_condition.views
    assert held_out["nll_bits_per_token"] == pytest.approx((views * guided + unguided) / (views + 1), rel=1e-6)
    assert not isinstance(load_prior(run, "bottom", "seed")[0], ImagePrior)
    # the training examples: view 0 with the geometry, view 1 without (geometry_dropout 0.5 of 2 views), blank
    from tmnet_jax.runs.sources import prior_sources

    _, source, test = prior_sources(run, prepared_tables, "top", "seed", config=resolved)
    with_geometry, without, blank = source[0], source[1], source[2]
    size = 8 + n  # PartVAE latent and the one-hot of the part
    assert with_geometry["cond"][:size].any() and not without["cond"][:size].any()
    np.testing.assert_array_equal(with_geometry["cond"], blank["cond"])
    assert without["image"].any() and not blank["image"].any()
    # held out: every view keeps the geometry, as when sampling
    np.testing.assert_array_equal(test[0]["cond"], test[1]["cond"])
    assert test[1]["cond"][:size].any() and test[1]["image"].any()
    textures = TextureModel.load(run)
    assert textures.image_guided
    from tmnet_jax.eval.guided import run_latents, shape_vectors

    shape = prepared_tables.split("test")[0]
    vectors = shape_vectors(textures, prepared_tables, run_latents(textures, run), shape)
    data = read_guides(run / "image_condition" / f"{shape}.npz")
    crops = part_crops(data["images"][0], data["part_ids"][0], len(prepared_tables.parts), 16)
    key = jax.random.key(3)
    inputs = textures.image_inputs(crops)
    guided = textures.sample_shape(vectors, key, images=inputs)
    again = textures.sample_shape(vectors, key, images=inputs)
    assert set(guided) == set(vectors) and textures.sample_shape(vectors, key).keys() == guided.keys()
    for p in guided:
        np.testing.assert_array_equal(guided[p]["top"], again[p]["top"])  # a function of (key, geometry, image)
    # classifier-free guidance: reproducible too; without a guide image it has nothing to amplify
    strong = textures.sample_shape(vectors, key, images=inputs, guidance=2.0)
    for p, drawn in textures.sample_shape(vectors, key, images=inputs, guidance=2.0).items():
        np.testing.assert_array_equal(strong[p]["top"], drawn["top"])
    for p, drawn in textures.sample_shape(vectors, key, guidance=2.0).items():
        np.testing.assert_array_equal(textures.sample_shape(vectors, key)[p]["top"], drawn["top"])
    # what the seed part's top prior is conditioned on differs with and without the guide (after 4 steps the
    # drawn maps may still agree)
    seed, prior = textures.plan.seed, textures.priors["top", "seed"]
    geometry = prior_condition(vectors[seed])[None]
    blank = textures.image_inputs(None)
    assert not np.allclose(prior.condition(geometry, inputs[[seed]]), prior.condition(geometry, blank[[seed]]))


def _guide_image(prepared_tables, run, tmp_path, camera):
    """A render of a held-out raw table from `camera` (the guide), written as PNG; returns its path and size."""
    from tmnet_jax.data.references import reference_parts
    from tmnet_jax.eval.guided import render_guide
    from tmnet_jax.sampling.textures import TextureModel

    of, _ = reference_parts(prepared_tables)
    image = render_guide(TextureModel.load(run), of(prepared_tables.split("test")[0]), camera)[0]
    path = tmp_path / "guide.png"
    save_png(path, image)
    return path, image.shape[:2]


@pytest.mark.slow
def test_texture_with_a_guide_image_writes_the_guide_and_ranks_results(prepared_tables, guided_run, tmp_path, capsys):
    from tmnet_jax.cli import main
    from tmnet_jax.cli.common import GUIDANCE_DEFAULT
    from tmnet_jax.geometry.cameras import read_camera, view_angle_error, write_camera
    from tmnet_jax.sampling.options import DEFAULT_GUIDANCE

    run, _ = guided_run
    camera = orbit_camera(35.0, 20.0, 3.0)
    image, size = _guide_image(prepared_tables, run, tmp_path, camera)
    raw = prepared_tables.raw_folder() / prepared_tables.split("test")[0]
    base = ["texture", "--workdir", str(run), "--shape", str(raw), "--num", "2", "--views", "2", "--size", "32"]
    out = tmp_path / "estimated"
    assert main([*base, "--image", str(image), "--best", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    estimated, _ = read_camera(out / "guide" / "camera.json")
    print(f"estimated camera of the guide: {view_angle_error(estimated, camera):.2f} deg off, IoU "
          f"{summary['guide']['silhouette_iou']:.3f}")  # fmt: skip
    assert summary["guide"]["camera"] == "estimated from the silhouette" and summary["guide"]["silhouette_iou"] > 0.8
    assert summary["guide"]["guidance"] == DEFAULT_GUIDANCE == GUIDANCE_DEFAULT
    assert (out / "guide" / "image.png").read_bytes() == image.read_bytes() and (out / "guide" / "masks.png").exists()
    ssim = {name: v["masked_ssim"] for name, v in summary["guide_similarity"].items()}
    assert summary["ranked"] == sorted(ssim, key=lambda n: -ssim[n])  # most similar first
    for name in summary["results"]:
        assert (out / name / "guide_view.png").exists() and (out / name / "shape.glb").exists()
    page = (out / "index.html").read_text()
    assert "guide/masks.png" in page and page.index(summary["ranked"][0]) < page.index(summary["ranked"][1])
    assert "silhouette IoU" in capsys.readouterr().out
    # the same with the camera given: the known camera's IoU, the same crops' results when the camera agrees
    known = tmp_path / "camera.json"
    write_camera(known, camera, size)
    given = tmp_path / "given"
    assert main([*base, "--image", str(image), "--camera", str(known), "--out", str(given), "--quiet"]) == 0
    record = json.loads((given / "summary.json").read_text())["guide"]
    assert record["camera"] == "from the camera file" and record["silhouette_iou"] > 0.9


@pytest.mark.slow
def test_guided_texture_is_reproduced_in_a_fresh_process(prepared_tables, guided_run, tmp_path):
    import os
    import subprocess
    import sys

    from tmnet_jax.cli import main
    from tmnet_jax.geometry.cameras import write_camera

    run, _ = guided_run
    camera = orbit_camera(300.0, 25.0, 3.2)
    image, size = _guide_image(prepared_tables, run, tmp_path, camera)
    write_camera(tmp_path / "camera.json", camera, size)
    raw = prepared_tables.raw_folder() / prepared_tables.split("test")[0]
    args = ["texture", "--workdir", str(run), "--shape", str(raw), "--num", "1", "--views", "1", "--size", "32"]
    args += ["--image", str(image), "--camera", str(tmp_path / "camera.json"), "--seed", "5", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "here")]) == 0
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=1"}
    command = [sys.executable, "-m", "tmnet_jax.cli", *args, "--out", str(tmp_path / "fresh")]
    subprocess.run(command, check=True, env=env, capture_output=True)
    here, fresh = sorted((tmp_path / "here").glob("*_0/*.png")), sorted((tmp_path / "fresh").glob("*_0/*.png"))
    assert [p.name for p in here] == [p.name for p in fresh] and here
    for a, b in zip(here, fresh):
        assert a.read_bytes() == b.read_bytes(), a.name


@pytest.mark.slow
def test_bad_guide_inputs_are_one_line_and_write_nothing(prepared_tables, guided_run, tmp_path, capsys):
    from tmnet_jax.cli import main

    run, _ = guided_run
    raw = prepared_tables.raw_folder() / prepared_tables.split("test")[0]
    not_image = tmp_path / "photo.png"
    not_image.write_text("this is not an image")
    image, _ = _guide_image(prepared_tables, run, tmp_path, orbit_camera(0.0, 20.0, 3.0))
    camera = tmp_path / "cam.json"
    camera.write_text(json.dumps({"eye": [0, 0, 3], "fov_deg": 35}))
    empty = tmp_path / "blank.png"
    save_png(empty, np.full((40, 40, 3), 255, np.uint8))
    cases = [
        (["--shape", str(raw), "--image", str(not_image)], "photo.png: not a readable image"),
        (["--shape", str(raw), "--image", str(image), "--camera", str(camera)], "look_at"),
        (["--shape", str(raw), "--image", str(empty)], "no foreground"),
        (["--shape", str(tmp_path / "nothing"), "--image", str(image)], "nothing"),
    ]
    for extra, words in cases:
        out = tmp_path / "out"
        assert main(["texture", "--workdir", str(run), "--num", "1", "--out", str(out), *extra]) == 2, extra
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and words in err[0], err
        assert not out.exists()


@pytest.mark.slow
def test_image_guided_evaluation_reports_guided_and_unguided(prepared_tables, guided_run, tmp_path):
    from tmnet_jax.eval.config import EvalConfig
    from tmnet_jax.eval.guided import evaluate_image_guided
    from tmnet_jax.inference import load_run

    run, _ = guided_run
    names = prepared_tables.split("test")[:1]
    report = evaluate_image_guided(
        load_run(run), prepared_tables, names, EvalConfig(guided_k=2), progress=False, sheet=tmp_path / "sheet.png"
    )
    assert report["shapes"] == 1 and report["samples"] == 2 and report["guidance"] == 0.0
    assert report["guided"] != report["unguided"]  # the guide changes the draws
    assert (
        report["per_shape"][0]["guided"] == report["guided"]
        and report["per_shape"][0]["unguided"] == report["unguided"]
    )
    g, u = report["guided"], report["unguided"]
    assert report["relative"]["histogram_emd_reduction"] == pytest.approx(1 - g["histogram_emd"] / u["histogram_emd"])
    assert report["dominant_colour"]["pairs"] == 2 and report["dominant_colour"]["guided_nearer"] in (0.0, 0.5, 1.0)
    camera = report["camera"]
    assert camera["known_iou"] > 0.9 and camera["estimated_iou"] > 0.8 and camera["angle_error_deg"] >= 0.0
    assert (tmp_path / "sheet.png").exists()
    print(f"micro run, 1 shape x 2: {report['guided']} guided, {report['unguided']} unguided, camera {camera}")


@pytest.mark.slow
def test_vgg16_image_features_train_and_sample(prepared_tables, encoded_tables_run, tmp_path):
    """The VGG16 path: the stage stores the logits of every part's crop (zeros for a part a view does not show),
    the top prior trains on them without an encoder, and sampling computes the same features from crops."""
    import shutil

    from tmnet_jax.models import vgg16 as V
    from tmnet_jax.runs.restore import load_prior, load_texture_vaes
    from tmnet_jax.runs.sources import prior_sources
    from tmnet_jax.sampling.textures import TextureModel
    from tmnet_jax.train.image_condition import render_image_conditions
    from tmnet_jax.train.pixelsnail import train_prior

    narrow = V.VGG16Config(widths=((4,), (4,), (8,), (8,), (8,)), hidden=16, classes=1000)
    rng = np.random.default_rng(0)
    weights = tmp_path / "vgg.npz"
    np.savez(weights, **{k: rng.normal(0, 0.1, s).astype(np.float32) for k, s in V.torchvision_keys(narrow).items()})
    config = micro(
        *GUIDED,
        "image_condition.features=vgg16",
        "image_condition.views=1",
        "texture_train.steps=2",
        "texture_train.checkpoint_every=2",
        "texture_train.log_every=10",
        "prior_geometry=descriptor",
    )
    run = tmp_path / "run"
    for folder in ("texture_vae", "encoded"):
        shutil.copytree(encoded_tables_run / folder, run / folder)
    with pytest.raises(ConfigError, match="--vgg16"):
        render_image_conditions(config, prepared_tables, run, progress=False)
    render_image_conditions(config, prepared_tables, run, vgg16=weights, vgg16_config=narrow, progress=False)
    shape = prepared_tables.split("train")[0]
    guides = read_guides(run / "image_condition" / f"{shape}.npz")
    n = len(prepared_tables.parts)
    assert guides["vgg16"].shape == (1, n, 1000)
    shown = set(np.unique(guides["part_ids"][0]).tolist()) - {-1}
    for p in range(n):
        assert guides["vgg16"][0, p].any() == (p in shown)  # zeros for a part the view does not show
    extractor = V.load_vgg16(weights, narrow)
    crops = part_crops(guides["images"][0], guides["part_ids"][0], n, config.image_condition.crop)
    from tmnet_jax.models.image_prior import vgg16_image_features

    np.testing.assert_allclose(vgg16_image_features(extractor, crops), guides["vgg16"][0], rtol=1e-4, atol=1e-4)
    _, source, _ = prior_sources(run, prepared_tables, "top", "seed", config=config)
    assert source[0]["image"].shape == (1000,) and not source[1]["image"].any()  # a view, then the blank example
    for level in ("top", "bottom"):
        train_prior(config, prepared_tables, run, level, "seed", progress=False)
    prior = load_prior(run, "top", "seed")[0]
    assert isinstance(prior, ImagePrior) and prior.encoder is None
    textures = TextureModel(
        load_texture_vaes(run)[0],
        {(lv, "seed"): load_prior(run, lv, "seed")[0] for lv in ("top", "bottom")},
        load_prior(run, "top", "seed")[1],
        "texture_vae",
        extractor,
    )
    np.testing.assert_allclose(textures.image_inputs(crops), guides["vgg16"][0], rtol=1e-4, atol=1e-4)
    from tmnet_jax.eval.guided import run_latents, shape_vectors

    vectors = shape_vectors(textures, prepared_tables, run_latents(textures, run), shape)
    seed = textures.plan.seed
    drawn = textures.sample_shape({seed: vectors[seed]}, jax.random.key(0), images=textures.image_inputs(crops))
    assert drawn[seed]["patches"].shape[0] == 6
