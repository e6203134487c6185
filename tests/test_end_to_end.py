"""End to end at a micro size: `tmnet train all`, then textured `tmnet generate` in fresh processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from browser import dump_dom, screenshot

from tmnet_jax.cli import main
from tmnet_jax.geometry.box import atlas_to_patches
from tmnet_jax.geometry.png import read_png_rgb, read_png_rgba

# every test here trains a run or loads one and generates from it
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def full_run(prepared_tables, micro_config_file, tmp_path_factory):
    run = tmp_path_factory.mktemp("full_run") / "run"
    args = [
        "train",
        "all",
        "--config",
        str(micro_config_file),
        "--data",
        str(prepared_tables.root),
        "--workdir",
        str(run),
        "--quiet",
    ]
    assert main(args) == 0
    return run, args


def test_train_all_runs_every_stage_and_resumes(full_run, capsys):
    run, args = full_run
    for stage in (
        "part_vae/surface",
        "part_vae/leg",
        "sp_vae",
        "texture_vae",
        "pixelsnail_top_seed",
        "pixelsnail_bottom_seed",
        "pixelsnail_top_others",
        "pixelsnail_bottom_others",
    ):
        assert (run / stage / "config.json").exists(), stage
    top_others = json.loads((run / "pixelsnail_top_others" / "config.json").read_text())
    index = json.loads((run / "encoded" / "index.json").read_text())
    # [PartVAE latent (8), one-hot of the part (9), seed texture features]
    assert top_others["prior_top"]["cond_dim"] == 8 + 9 + index["feature_dim"]
    # train all evaluates every stage as `tmnet train <stage>` does: RUN/<stage>/eval.json
    part_eval = json.loads((run / "part_vae" / "eval.json").read_text())
    assert set(part_eval["groups"]) <= {"surface", "leg"} and part_eval["vertex_error"] > 0
    assert {"codes", "shapes"} <= set(json.loads((run / "sp_vae" / "eval.json").read_text()))
    assert json.loads((run / "texture_vae" / "eval.json").read_text())["checkpoint_step"] == 4
    for prior in ("top_seed", "bottom_seed", "top_others", "bottom_others"):
        report = json.loads((run / f"pixelsnail_{prior}" / "eval.json").read_text())
        assert report["tokens"] > 0 and report["nll_bits_per_token"] > 0, prior
    capsys.readouterr()
    assert main(args) == 0  # everything is done: nothing is trained again
    out = capsys.readouterr().out
    assert out.count("already trained") == 8 and "0 shapes encoded" in out
    assert out.count("held-out NLL") == 4 and "held-out test" in out  # and evaluated again


def _generate(run: Path, out: Path, *extra: str, cache: Path | None = None) -> None:
    """`tmnet generate` in a fresh process; cache: its --compile-cache folder (None: the tests' shared one)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    if cache is not None:
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
    subprocess.run(
        [
            sys.executable,
            "-m",
            "tmnet_jax.cli",
            *(["--compile-cache", str(cache)] if cache is not None else []),
            "generate",
            "--workdir",
            str(run),
            "--out",
            str(out),
            "--quiet",
            "--views",
            "2",
            "--size",
            "64",
            *extra,
        ],
        env=env,
        check=True,
        capture_output=True,
        text=True,
    )


def test_textured_generation_in_a_fresh_process_reproduces_a_sample(full_run, tmp_path):
    run, _ = full_run
    cache = tmp_path / "xla"
    _generate(run, tmp_path / "a", "--num", "2", "--seed", "3", cache=cache)
    compiled = sorted(p.name for p in cache.glob("*-cache"))
    traced = sorted((p.name, p.stat().st_mtime_ns) for p in (cache / "programs").glob("*.jaxexport"))
    assert compiled and traced  # the first process wrote its compiled and its traced programs
    _generate(run, tmp_path / "b", "--num", "2", "--seed", "3", cache=cache)
    # the second one reads them back: it traces no kept program again (it may store a compilation that crossed
    # the 0.2 s threshold on a busy machine, so only "kept" is asserted for those)
    assert set(compiled) <= {p.name for p in cache.glob("*-cache")}
    assert traced == sorted((p.name, p.stat().st_mtime_ns) for p in (cache / "programs").glob("*.jaxexport"))
    shape = tmp_path / "a" / "shape_3_0000"
    for name in (
        "shape.glb",
        "shape.obj",
        "shape.mtl",
        "structure.json",
        "views.png",
        "preview.png",
        "renders/view_01.png",
    ):
        assert (shape / name).exists(), name
    atlas = sorted(shape.glob("*surface*.png"))
    assert atlas, sorted(p.name for p in shape.iterdir())
    rgba = read_png_rgba(atlas[0])
    assert set(np.unique(rgba[..., 3])) <= {0, 255}
    again = tmp_path / "b" / "shape_3_0000"
    assert (shape / "shape.obj").read_text() == (again / "shape.obj").read_text()
    np.testing.assert_array_equal(read_png_rgba(atlas[0]), read_png_rgba(again / atlas[0].name))
    page = (tmp_path / "a" / "index.html").read_text()
    assert "shape_3_0000/preview.png" in page and "shape_3_0001/shape.glb" in page
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    assert summary["checks"]["finite"] == 2 and len(summary["seconds_per_shape"]) == 2
    # each part's share of transparent texels, as in its written atlas
    transparent = json.loads((shape / "structure.json").read_text())["transparent"]
    assert transparent["surface"] == pytest.approx(float((atlas_to_patches(rgba)[..., 3] == 0).mean()), abs=1e-5)
    assert summary["holes"]["surface"]["of"] == 2
    for target, source in json.loads((shape / "structure.json").read_text())["texture_from"].items():
        np.testing.assert_array_equal(
            read_png_rgba(shape / f"shape_{target}.png"), read_png_rgba(shape / f"shape_{source}.png")
        )


def test_mirror_partners_take_their_pairs_texture(full_run):
    from tmnet_jax.errors import TmnetError
    from tmnet_jax.sampling.geometry import GeometryModel
    from tmnet_jax.sampling.textures import TextureModel, geometry_vectors

    run, _ = full_run
    geometry, textures = GeometryModel.load(run), TextureModel.load(run)
    sample = geometry.decode(geometry.sample_latents(1, seed=5))[0]
    vectors = geometry_vectors(textures.config.prior_geometry, sample.exists, sample.part_latents)
    present = sorted(p for p in vectors if p != 0)
    assert len(present) >= 2, present
    a, b = present[:2]
    key = jax.random.key(0)
    drawn = textures.sample_shape(vectors, key, shared={b: a})
    np.testing.assert_array_equal(drawn[b]["patches"], drawn[a]["patches"])
    independent = textures.sample_shape(vectors, key)
    assert set(independent) == set(drawn) == set(vectors)
    for bad in ({0: a}, {b: 99}, {b: a, a: 0}):
        with pytest.raises(TmnetError, match="cannot take"):
            textures.sample_shape(vectors, key, shared=bad)


def test_texture_a_given_shape(prepared_tables, full_run, tmp_path, capsys):
    run, _ = full_run
    raw = sorted(p for p in (prepared_tables.root.parent / "raw").iterdir() if not p.name.startswith("."))[0]
    out = tmp_path / "textured"
    assert (
        main(
            [
                "texture",
                "--workdir",
                str(run),
                "--shape",
                str(raw),
                "--num",
                "2",
                "--out",
                str(out),
                "--quiet",
                "--views",
                "2",
                "--size",
                "64",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"] == [f"{raw.name}_0", f"{raw.name}_1"] and "surface" in summary["parts"]
    assert 0.0 <= summary["diversity_1_minus_ssim"] <= 2.0
    for name in summary["results"]:
        assert (out / name / "shape.glb").exists() and (out / name / "views.png").exists()
        for target, source in json.loads((out / name / "structure.json").read_text())["texture_from"].items():
            np.testing.assert_array_equal(
                read_png_rgba(out / name / f"shape_{target}.png"), read_png_rgba(out / name / f"shape_{source}.png")
            )
    assert "diversity" in capsys.readouterr().out
    assert main(["texture", "--workdir", str(run), "--shape", str(tmp_path), "--num", "1", "--out", str(out)]) == 2
    # a guide image for a run whose priors are not image-guided: one line, nothing written
    from tmnet_jax.geometry.png import save_png

    photo = tmp_path / "photo.png"
    save_png(photo, np.zeros((32, 32, 3), np.uint8))
    guided = tmp_path / "guided"
    args = ["texture", "--workdir", str(run), "--shape", str(raw), "--image", str(photo), "--out", str(guided)]
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not image-guided" in err[0] and not guided.exists()


def test_interpolate_two_shapes(prepared_tables, full_run, tmp_path):
    run, _ = full_run
    a, b = (prepared_tables.root / "shapes" / name for name in prepared_tables.split("train")[:2])
    out = tmp_path / "interp"
    assert (
        main(
            [
                "interpolate",
                "--workdir",
                str(run),
                "--a",
                str(a),
                "--b",
                str(b),
                "--steps",
                "3",
                "--out",
                str(out),
                "--quiet",
                "--views",
                "2",
                "--size",
                "64",
            ]
        )
        == 0
    )
    summary = json.loads((out / "summary.json").read_text())
    assert summary["results"] == ["step_00", "step_01", "step_02"] and summary["latent_distance"] > 0
    assert (out / "strip.png").exists() and (out / "step_01" / "shape.glb").exists()
    assert main(["interpolate", "--workdir", str(run), "--a", str(tmp_path), "--b", str(b), "--out", str(out)]) == 2


def test_eval_reports_every_metric(prepared_tables, full_run, tmp_path):
    """Every metric of the paper's protocol, with random LPIPS and FID Inception weights (real networks, numbers
    without meaning) against the ground-truth meshes that `data prepare` recorded."""
    from test_fid_inception import random_weight as inception_weight
    from test_lpips import random_weight

    from tmnet_jax.models.fid_inception import state_dict_shapes
    from tmnet_jax.models.lpips import weight_shapes

    run, _ = full_run
    out = tmp_path / "eval.json"
    lpips, fid = tmp_path / "lpips.npz", tmp_path / "fid.npz"
    np.savez(lpips, **{k: random_weight(k, s, 0) for k, s in weight_shapes().items()})
    np.savez(fid, **{k: inception_weight(k, s, 0) for k, s in state_dict_shapes().items()})
    small = ["--views", "2", "--size", "64", "--generated", "2", "--diversity-shapes", "1", "--diversity-k", "2"]
    common = ["eval", "--workdir", str(run), "--data", str(prepared_tables.root), "--quiet"] + small
    assert main(common + ["--lpips", str(lpips), "--fid-weights", str(fid), "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    auto = report["autoencoding"]
    assert auto["shapes"] == len(prepared_tables.split("test"))
    for metric in ("ssim_alpha", "ssim_color", "lpips"):  # the means of the per-shape rows
        assert auto[metric] == pytest.approx(np.mean([r[metric] for r in auto["per_shape"]]))
    assert auto["lpips"] > 0
    assert auto["protocol"]["views"] == 2 and auto["protocol"]["reference"].startswith("ground truth: ")
    assert {"psnr", "alpha_accuracy", "perplexity_top"} <= set(report["texture"])
    assert set(report["priors"]) == {"top_seed", "top_others", "bottom_seed", "bottom_others"}
    assert report["fid"]["value"] > 0 and report["fid"]["protocol"]["generated"] == 2
    assert report["fid"]["images"] == {"generated": 4, "reference": 2 * len(prepared_tables.split("train"))}
    assert np.isfinite(report["kid"]["value"]) and report["kid"]["stderr"] >= 0
    assert report["fid"]["texture_vae_fd"] > 0 and "not comparable" in report["fid"]["texture_vae_note"]
    div = report["diversity"]
    assert div["textures_per_shape"] == 2 and div["lpips"] > 0 and div["one_minus_ssim"] > 0  # two textures differ
    assert div["one_minus_ssim"] == pytest.approx(np.mean(list(div["per_shape"].values())))
    assert set(div["lpips_per_shape"]) == set(div["per_shape"])
    assert report["novelty"]["chamfer"]["nearest_training"]["count"] == 2
    nearest = report["novelty"]["ssim"]
    assert nearest["views"] == 6 and nearest["nearest_ssim"]["count"] == 2
    assert {r["nearest"] for r in nearest["per_sample"]} <= set(prepared_tables.split("train"))
    holes = report["holes"]
    assert holes["part"] == "surface" and holes["patch"] == "front" and holes["generated"]["shapes"] == 2
    assert holes["training"]["shapes"] == len(prepared_tables.split("train"))
    assert 0.0 <= holes["total_variation"] <= 1.0
    assert sum(holes["generated"]["counts"].values()) == pytest.approx(1.0)
    assert {"shapes", "samples", "keep_fraction", "per_shape"} <= set(holes["textured"])
    consistency = report["part_consistency"]
    assert consistency["generated"]["count"] + 0 <= 2 and consistency["data"]["count"] >= 1
    held_out = report["kid"]["texture_vae_kid_held_out"]
    assert held_out["held_out_parts"] > 0
    assert np.isfinite(held_out["generated_vs_held_out"]["kid"]) and np.isfinite(
        held_out["training_vs_held_out"]["kid"]
    )
    # without weight files: null with the reason, and the TextureVAE-feature distances still there
    bare = tmp_path / "bare.json"
    assert main(common + ["--json", str(bare), "--max-shapes", "1"]) == 0
    report = json.loads(bare.read_text())
    assert report["autoencoding"]["lpips"] is None and "--lpips" in report["autoencoding"]["lpips_note"]
    assert report["fid"]["value"] is None and "--fid-weights" in report["fid"]["reason"]
    assert report["kid"]["value"] is None and np.isfinite(report["kid"]["texture_vae_kid"]["kid"])


def test_eval_names_the_flag_of_a_missing_weights_file(prepared_tables, full_run, tmp_path, capsys):
    run, _ = full_run
    missing = tmp_path / "pt_inception.npz"
    args = ["eval", "--workdir", str(run), "--data", str(prepared_tables.root), "--fid-weights", str(missing)]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--fid-weights" in err[0] and "pt_inception-2015-12-05" in err[0]


INFERENCE_ONLY = """
import json, sys
import flax.nnx  # flax itself imports optax (flax.nnx.training.optimizer): the baseline
baseline = sorted(m for m in sys.modules if m == "optax" or m.startswith("optax."))
from tmnet_jax.inference import load_run

run = load_run(sys.argv[1])
shape = run.generate_one(0, seed=1)
optax = set(m for m in sys.modules if m == "optax" or m.startswith("optax."))
print(json.dumps({"train": sorted(m for m in sys.modules if m.startswith("tmnet_jax.train")),
                  "optax_added": sorted(optax - set(baseline)),
                  "name": shape.name, "parts": sorted(shape.parts)}))
"""


def test_loading_a_run_for_inference_imports_no_training_code(full_run):
    """In a fresh process: load_run and a textured sample import nothing from tmnet_jax.train, and no optax
    module beyond what flax.nnx itself imports."""
    run, _ = full_run
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", INFERENCE_ONLY, str(run)], env=env, capture_output=True, text=True, check=True
    )
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["train"] == [] and report["optax_added"] == []
    assert report["name"] == "shape_1_0000" and "surface" in report["parts"]


def test_inference_api_matches_the_cli_results(full_run, tmp_path):
    from tmnet_jax.inference import load_run
    from tmnet_jax.pipeline.results import write_textured

    run, _ = full_run
    _generate(run, tmp_path / "cli", "--num", "2", "--seed", "4")  # both shapes in one batch (--batch-shapes 8)
    loaded = load_run(run)
    shapes = loaded.generate(2, seed=4)  # one at a time: the same results
    assert [s.name for s in shapes] == ["shape_4_0000", "shape_4_0001"]
    write_textured(tmp_path / "api" / shapes[1].name, shapes[1], views=2, size=64)
    for name in ("shape.obj", "structure.json"):
        assert (tmp_path / "api" / "shape_4_0001" / name).read_bytes() == (
            tmp_path / "cli" / "shape_4_0001" / name
        ).read_bytes()
    for atlas in (tmp_path / "cli" / "shape_4_0001").glob("shape_*.png"):
        np.testing.assert_array_equal(
            read_png_rgba(atlas), read_png_rgba(tmp_path / "api" / "shape_4_0001" / atlas.name)
        )
    geometry = loaded.generate_geometry(2, seed=4)
    np.testing.assert_array_equal(geometry[1].shape.vertices, shapes[1].geometry.shape.vertices)


def _drawn(image: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels of a viewer screenshot that are not its white background."""
    return np.abs(image[..., :3].astype(np.int16) - 255).max(-1) > 12


def test_the_gallery_opens_each_shape_in_a_3d_viewer_in_chromium(full_run, tmp_path):
    """A generated gallery in a real headless Chromium: the card opens viewer.html, which loads the shape's GLB
    (every part a material), draws it (at least 5 % of the canvas), colours the parts by name on request, and
    reports no console error."""
    run, _ = full_run
    out = tmp_path / "gallery"
    _generate(run, out, "--num", "1", "--seed", "1")
    shape = out / "shape_1_0000"
    assert 'href="shape_1_0000/viewer.html"' in (out / "index.html").read_text()
    parts = json.loads((shape / "structure.json").read_text())["transparent"]
    page = f"file://{shape / 'viewer.html'}"
    for attempt in range(3):  # the first page load of a fresh profile can miss its budget on a busy machine
        dom = dump_dom(page + "#still", tmp_path / f"dom{attempt}")
        if 'data-state="loaded"' in dom:
            break
    assert 'data-state="loaded"' in dom and f'data-materials="{len(parts)}"' in dom, dom[-1500:]
    assert '<pre id="log"></pre>' in dom, dom[dom.find('<pre id="log">') :][:1500]  # no console error
    textured = read_png_rgb(screenshot(page + "#still,alone", tmp_path / "textured.png", tmp_path / "p1"))
    coloured = read_png_rgb(screenshot(page + "#parts,still,alone", tmp_path / "parts.png", tmp_path / "p2"))
    for image in (textured, coloured):
        assert _drawn(image).mean() >= 0.05, _drawn(image).mean()
    # in part colours, the drawn pixels take the chromaticities of the parts' label colours (shading changes
    # their brightness; the silhouette's anti-aliased pixels, blended with the background, are left out)
    from scipy import ndimage

    from tmnet_jax.pipeline.labels import label_color

    chroma = lambda c: c / np.maximum(c.sum(-1, keepdims=True), 1e-6)  # noqa: E731
    labels = chroma(np.array([label_color(p)[:3] for p in parts]))
    inside = ndimage.binary_erosion(_drawn(coloured), iterations=2)

    def in_label_colours(image):
        nearest = np.linalg.norm(chroma(image[inside].astype(np.float64))[:, None] - labels[None], axis=-1).min(1)
        return float((nearest < 0.15).mean())

    assert in_label_colours(coloured) > 0.8 > 2 * in_label_colours(textured), (
        in_label_colours(coloured),
        in_label_colours(textured),
    )
