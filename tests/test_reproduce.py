"""`tmnet reproduce` at micro scale: table-5 (re-baked data, one run per l) and fig-21 (an ablation run that
copies the shared stages and trains its own priors), resumed without retraining."""

import json

import pytest
from micro_config import PATH as MICRO_CONFIG

from tmnet_jax.cli import main
from tmnet_jax.eval.config import EvalConfig
from tmnet_jax.pipeline.reproduce import Scale, reproduce

pytestmark = pytest.mark.slow

MICRO = Scale(
    "micro",
    str(MICRO_CONFIG),
    (),
    EvalConfig(views=2, size=32, generated=2, diversity_shapes=1, diversity_k=2),
    study_textures=1,
    table5_l=(16, 32),
)


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """One reproduce folder for the module: every table trains what it lacks, so each test stands alone, and
    together they train the shared tm-net run once."""
    return tmp_path_factory.mktemp("reproduce")


def test_table_5_rebakes_trains_one_run_per_l_and_resumes(prepared_tables, work):
    tmp_path = work
    report = reproduce("table-5", prepared_tables.root, tmp_path, scale=MICRO, progress=False)
    assert [(r["variant"], r["l"]) for r in report["rows"]] == [("l16", 16), ("tm-net", 32)]
    assert json.loads((tmp_path / "data" / "l16" / "manifest.json").read_text())["l"] == 16
    for row in report["rows"]:
        m = row["metrics"]
        assert 0 < m["ssim_alpha"] <= 1 and 0 < m["ssim_color"] <= 1 and m["lpips"] is None
        assert m["protocol"]["reference"].startswith("ground truth") and row["train_seconds"]["cpu"] > 0
    if not (tmp_path / "fig-21.json").exists():  # run first: autoencoding needs no prior
        assert not (tmp_path / "runs" / "tm-net" / "pixelsnail_top_seed").exists()
    page = (tmp_path / "table-5.md").read_text()
    assert "| l = 16 | 16 |" in page and "0.837" in page and "SSIM colour" in page
    kept = (tmp_path / "table-5" / "l16.json").stat().st_mtime_ns
    again = reproduce("table-5", prepared_tables.root, tmp_path, scale=MICRO, progress=False)
    assert (tmp_path / "table-5" / "l16.json").stat().st_mtime_ns == kept
    assert [r["metrics"] for r in again["rows"]] == [r["metrics"] for r in report["rows"]]


def test_fig_21_trains_an_ablation_on_the_shared_stages(prepared_tables, work):
    tmp_path = work
    report = reproduce("fig-21", prepared_tables.root, tmp_path, scale=MICRO, progress=False)
    main_row, blind = report["rows"]
    assert main_row["metrics"]["seed_texture_condition"] is True and blind["metrics"]["seed_texture_condition"] is False
    runs = tmp_path / "runs"
    for stage in ("part_vae/surface", "sp_vae", "texture_vae", "pixelsnail_top_seed"):  # copied, not trained again
        trained = (runs / "tm-net" / stage / "metrics.jsonl").read_text()
        assert (runs / "no-seed-texture" / stage / "metrics.jsonl").read_text() == trained
    cond = {
        name: json.loads((runs / name / "pixelsnail_top_others" / "config.json").read_text())["prior_top"]["cond_dim"]
        for name in ("tm-net", "no-seed-texture")
    }
    feature_dim = json.loads((runs / "tm-net" / "encoded" / "index.json").read_text())["feature_dim"]
    assert cond["tm-net"] - cond["no-seed-texture"] == feature_dim
    for row in report["rows"]:
        assert (
            row["metrics"]["coherence_generated"]["count"] >= 1
            and "top_others" in row["metrics"]["prior_nll_bits_per_token"]
        )
    assert "others on geometry alone" in (tmp_path / "fig-21.md").read_text()


def test_reproduce_errors_are_one_line(prepared_tables, tmp_path, capsys):
    with pytest.raises(SystemExit) as usage:
        main(["reproduce", "table-9", "--data", str(prepared_tables.root), "--workdir", str(tmp_path)])
    assert usage.value.code == 2
    args = ["reproduce", "table-2", "--data", str(prepared_tables.root), "--workdir", str(tmp_path)]
    assert main([*args, "--weights", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "invalid choice: 'table-9'" in err[0] and "--weights must be a folder" in err[1]


def test_tables_2_3_4_and_fig_19_share_one_run(prepared_tables, work, tmp_path):
    """One workdir: table-2 trains tm-net to the TextureVAE, table-3 continues it to the priors, table-4 and fig-19
    reuse it; with random LPIPS weights in --weights (a real network, numbers without meaning)."""
    import numpy as np
    from test_lpips import random_weight

    from tmnet_jax.models.lpips import weight_shapes

    weights = tmp_path / "weights"
    weights.mkdir()
    np.savez(weights / "lpips.npz", **{k: random_weight(k, s, 0) for k, s in weight_shapes().items()})
    two = reproduce("table-2", prepared_tables.root, work, weights=weights, scale=MICRO, progress=False)
    assert two["rows"][0]["metrics"]["lpips"] > 0 and two["weights"]["fid"] is None
    three = reproduce("table-3", prepared_tables.root, work, weights=weights, scale=MICRO, progress=False)
    fid = three["rows"][0]["metrics"]["fid"]
    assert fid["value"] is None and "--fid-weights" in fid["reason"] and fid["texture_vae_fd"] > 0
    texture_vae = (work / "runs" / "tm-net" / "texture_vae" / "metrics.jsonl").read_text()
    four = reproduce("table-4", prepared_tables.root, work, weights=weights, scale=MICRO, progress=False)
    metrics = four["rows"][0]["metrics"]
    assert metrics["lpips"] > 0 and metrics["textures_per_shape"] == 2
    study = json.loads((work / "table-4" / "study" / "study.json").read_text())
    assert len(study["pairs"]) == len(prepared_tables.split("test")) and not study["skipped"]
    assert (work / "runs" / "tm-net" / "texture_vae" / "metrics.jsonl").read_text() == texture_vae  # not retrained
    nineteen = reproduce("fig-19", prepared_tables.root, work, scale=MICRO, progress=False)
    assert [r["metrics"]["seed_part"] for r in nineteen["rows"]] == ["surface", "left_leg1"]
    assert (work / "fig-19" / "seed-left_leg1.png").exists()
    for table in ("table-2", "table-3", "table-4", "fig-19"):
        assert (work / f"{table}.md").read_text().startswith("# ")


KILLABLE = """
import sys
sys.path.insert(0, sys.argv[3])
from test_reproduce import MICRO
from tmnet_jax.pipeline.reproduce import reproduce
reproduce("table-2", sys.argv[1], sys.argv[2], scale=MICRO, progress=False)
"""


def test_a_killed_reproduce_resumes_without_redoing_finished_stages(prepared_tables, tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    work = tmp_path / "work"
    args = [sys.executable, "-c", KILLABLE, str(prepared_tables.root), str(work), str(Path(__file__).parent)]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sp_vae = work / "runs" / "tm-net" / "sp_vae" / "config.json"
    deadline = time.time() + 300
    while time.time() < deadline and not sp_vae.exists() and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert sp_vae.exists() and not (work / "table-2.json").exists()
    part_vae = (work / "runs" / "tm-net" / "part_vae" / "surface" / "metrics.jsonl").read_text()
    finished = subprocess.run(args, env=env, capture_output=True, text=True)
    assert finished.returncode == 0, finished.stderr[-2000:]
    report = json.loads((work / "table-2.json").read_text())
    # the row is the evaluation of the run the resumed job finished
    from tmnet_jax.eval.render_compare import RenderProtocol
    from tmnet_jax.eval.run import autoencoding
    from tmnet_jax.inference import load_run

    run = load_run(work / "runs" / "tm-net", priors=False)
    again = autoencoding(run, prepared_tables, prepared_tables.split("test"), RenderProtocol(2, 32), progress=False)
    assert report["rows"][0]["metrics"]["ssim_alpha"] == pytest.approx(again["ssim_alpha"], abs=1e-6)
    assert (work / "runs" / "tm-net" / "part_vae" / "surface" / "metrics.jsonl").read_text() == part_vae


def test_fig_16_trains_image_guided_priors_on_the_shared_stages(prepared_tables, work):
    from dataclasses import replace

    scale = replace(MICRO, evaluation=replace(MICRO.evaluation, guided_k=2))
    report = reproduce("fig-16", prepared_tables.root, work, scale=scale, progress=False)
    (row,) = report["rows"]
    m = row["metrics"]
    assert m["shapes"] == len(prepared_tables.split("test")) and m["samples"] == 2
    assert [r["shape"] for r in m["per_shape"]] == prepared_tables.split("test")
    for mode in ("guided", "unguided"):
        assert 0.0 < m[mode]["masked_ssim"] <= 1.0 and m[mode]["histogram_emd"] >= 0.0
    assert 0.0 < m["camera"]["estimated_iou"] <= 1.0 and m["camera"]["known_iou"] > 0.9
    runs = work / "runs"
    for stage in ("part_vae/surface", "sp_vae", "texture_vae"):  # copied from tm-net, not trained again
        assert (runs / "image-guided" / stage / "metrics.jsonl").read_text() == (
            runs / "tm-net" / stage / "metrics.jsonl"
        ).read_text()
    top = json.loads((runs / "image-guided" / "pixelsnail_top_seed" / "config.json").read_text())
    assert top["image_condition"]["enabled"] and (runs / "image-guided" / "image_condition" / "index.json").exists()
    page = (work / "fig-16.md").read_text()
    assert "masked SSIM, guided" in page and (work / "fig-16" / m["previews"]).exists()
