"""`tmnet_jax.runs.export`: a run reduced to its model items at reduced precision loads and decodes like the
original; shipped runs resolve by name; training refuses an exported run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tmnet_jax.errors import TmnetError
from tmnet_jax.runs.export import export_run, folder_bytes

OLD_RUN = Path(__file__).resolve().parent / "data" / "run_0_1" / "run"


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    dest = tmp_path_factory.mktemp("export") / "run16"
    record = export_run(OLD_RUN, dest, "float16")
    assert record["bytes"] == folder_bytes(dest) and record["dtype"] == "float16"
    assert set(record["stages"]) >= {"sp_vae", "texture_vae", "pixelsnail_top_seed", "part_vae/surface"}
    return dest


def test_export_keeps_model_items_only_in_the_chosen_dtype(exported):
    from tmnet_jax.runs.checkpoints import Checkpoints
    from tmnet_jax.runs.layout import RunLayout

    layout = RunLayout(exported)
    record = json.loads(layout.export_path.read_text())
    assert record["dtype"] == "float16" and record["exact"] == ["texture_vae"]
    for stage, step in record["stages"].items():
        folder = layout.checkpoints_dir(stage)
        assert [p.name for p in folder.iterdir() if p.is_dir()] == [str(step)]
        items = sorted(p.name for p in (folder / str(step)).iterdir() if p.is_dir())
        assert items == ["model"], (stage, items)
        ckpt = Checkpoints(folder, read_only=True)
        model, _ = ckpt.read_model_item()
        ckpt.close()
        dtypes = {np.asarray(x).dtype for x in __import__("jax").tree.leaves(model) if np.asarray(x).dtype.kind == "f"}
        assert dtypes == ({np.dtype(np.float32)} if stage == "texture_vae" else {np.dtype(np.float16)}), stage
    assert (exported / "encoded" / "index.json").exists() and not list((exported / "encoded").glob("*.npz"))
    assert folder_bytes(exported) < 0.75 * folder_bytes(OLD_RUN)


def test_exported_run_decodes_like_the_original(exported):
    from tmnet_jax.inference import load_run

    a, b = load_run(OLD_RUN), load_run(exported)
    z = a.geometry.sample_latents(3, seed=1)
    for x, y in zip(a.geometry.decode(z), b.geometry.decode(z)):
        assert np.abs(x.shape.vertices - y.shape.vertices).max() < 1e-3
    shape = a.generate_one(0, 0)
    parts = np.array(sorted(shape.textures))
    maps = tuple(np.stack([shape.textures[p][level] for p in parts]) for level in a.textures.levels)
    decoded_a = a.textures.texture_vaes.decode(maps, parts)
    decoded_b = b.textures.texture_vaes.decode(maps, parts)
    np.testing.assert_array_equal(decoded_a, decoded_b)  # the TextureVAE stays float32
    other = b.generate_one(0, 0)
    for part, texture in other.textures.items():
        assert np.isfinite(texture["patches"]).all() and texture["patches"].std() > 0, part


def test_export_refuses_an_existing_folder_and_a_non_run(exported, tmp_path):
    with pytest.raises(TmnetError, match="already exists"):
        export_run(OLD_RUN, exported)
    with pytest.raises(TmnetError):
        export_run(tmp_path, tmp_path / "out")
    with pytest.raises(TmnetError, match="dtype"):
        export_run(OLD_RUN, tmp_path / "x", "int8")


def test_training_refuses_an_exported_run(exported, prepared_tables, micro_config_file, tmp_path):
    import shutil
    import subprocess
    import sys

    run = tmp_path / "run"
    shutil.copytree(exported, run)
    cmd = [sys.executable, "-m", "tmnet_jax.cli", "train", "sp-vae", "--config", str(micro_config_file), "--data",
           str(prepared_tables.root), "--workdir", str(run), "--allow-other-data", "--quiet"]  # fmt: skip
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 2, result.stderr[-2000:]
    assert "an exported run" in result.stderr and "train into another --workdir" in result.stderr


def test_shipped_runs_resolve_by_name_unless_a_folder_of_that_name_exists(tmp_path, monkeypatch):
    from tmnet_jax.runs.shipped import SHIPPED_RUNS, resolve_run, shipped_run

    assert set(SHIPPED_RUNS) == {"demo-chair"}
    packaged = shipped_run("demo-chair")
    assert packaged is not None and (packaged / "provenance.json").is_file()
    assert resolve_run("demo-chair") == packaged
    assert shipped_run("no-such-run") is None and resolve_run("no-such-run") == Path("no-such-run")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo-chair").mkdir()
    assert resolve_run("demo-chair") == Path("demo-chair")


def test_eval_of_an_exported_run_reports_the_priors_recorded_held_out_nll(exported, prepared_tables, tmp_path):
    """An exported run has no encoded maps: `tmnet eval` takes each prior's held-out numbers from its eval.json
    (None where the stage has none) and computes everything else."""
    from tmnet_jax.eval.config import EvalConfig
    from tmnet_jax.eval.run import evaluate_run

    small = EvalConfig(views=1, size=32, generated=2, diversity_shapes=1, diversity_k=2, holes_k=1)
    report = evaluate_run(exported, prepared_tables, small, tmp_path / "eval.json", progress=False)
    assert set(report["priors"]) == {"top_seed", "top_others", "bottom_seed", "bottom_others"}
    assert all(v is None or v["from"] == "the run's eval.json" for v in report["priors"].values())
    assert report["holes"]["generated"]["shapes"] == 2 and report["autoencoding"]["shapes"] >= 1
