"""`tmnet info PATH` on real folders (a run written by tmnet, the prepared tables and their raw shapes, a
results folder of the result writer, a demo-shaped folder, folders that are none of these), and the line a
command that loads a run gives for a folder that holds one."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli

from tmnet_jax.cli import main
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.export import box_part_mesh
from tmnet_jax.inference.shapes import TexturedShape
from tmnet_jax.pipeline.info import describe
from tmnet_jax.pipeline.info_text import info_lines
from tmnet_jax.pipeline.results import gallery_item, write_gallery, write_summary, write_textured
from tmnet_jax.runs.layout import RunLayout

# a run folder tmnet wrote: a micro run of every stage on 6 procedural tables (its README)
OLD_RUN = Path(__file__).resolve().parent / "data" / "run_0_1" / "run"
STAGES = [
    "part_vae/surface",
    "part_vae/leg",
    "sp_vae",
    "texture_vae",
    "pixelsnail_top_seed",
    "pixelsnail_bottom_seed",
    "pixelsnail_top_others",
    "pixelsnail_bottom_others",
]


@pytest.fixture(scope="module")
def run_parent(prepared_tables, tmp_path_factory) -> Path:
    """PARENT/run: a copy of the old run, bound to the prepared tables (which it was trained on, the same recipe),
    with the held-out reports of its PartVAEs and TextureVAE and a provenance record."""
    parent = tmp_path_factory.mktemp("info") / "parent"
    shutil.copytree(OLD_RUN, parent / "run")
    layout = RunLayout(parent / "run")
    layout.bind_dataset(prepared_tables)
    layout.write_eval(
        "part_vae",
        {"split": "test", "vertex_error": 0.02, "groups": {"surface": {"parts": 1, "vertex_error": 0.03}}},
    )
    layout.write_eval("texture_vae", {"split": "test", "psnr": 21.5, "per_shape": [1, 2], "checkpoint_step": 2})
    atomic_write_json(layout.provenance_path, {"commit": "0123abc", "command": ["tmnet", "train", "all"]})
    return parent


def test_info_on_a_run_lists_every_stage_with_its_steps_and_held_out_numbers(run_parent, prepared_tables):
    info = describe(run_parent / "run")
    assert info["kind"] == "run" and (info["category"], info["l"]) == ("table", 32)
    assert info["dataset"]["root"] == str(prepared_tables.root.resolve()) and info["dataset"]["found"]
    assert info["seed_part"] == "surface" and info["image_guided"] is False
    assert [s["stage"] for s in info["stages"]] == STAGES
    assert all(s["started"] and s["checkpoint_step"] == 4 and s["steps"] == 4 for s in info["stages"])
    stages = {s["stage"]: s for s in info["stages"]}
    assert stages["part_vae/surface"]["eval"] == {"parts": 1, "vertex_error": 0.03}
    assert stages["texture_vae"]["eval"] == {"psnr": 21.5} and stages["texture_vae"]["eval_step"] == 2
    assert "eval" not in stages["sp_vae"]
    assert info["provenance"] == {"commit": "0123abc", "command": ["tmnet", "train", "all"]}

    lines = info_lines(info)
    assert lines[0] == f"{run_parent / 'run'}: run folder: table, l = 32, 8 of 8 stages with a checkpoint"
    assert "  seed part: surface; image-guided top priors: no" in lines
    assert any(line.split() == ["texture_vae", "4", "/", "4", "steps"] for line in lines)
    assert "      psnr 21.5, evaluated at step 2" in lines
    assert "    commit: 0123abc" in lines and '    command: ["tmnet", "train", "all"]' in lines


def test_info_json_on_the_command_line(run_parent, capsys):
    capsys.readouterr()
    assert main(["info", str(run_parent / "run"), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "run" and len(info["stages"]) == len(STAGES)


def test_info_on_a_data_set_and_its_raw_shapes(prepared_tables):
    info = describe(prepared_tables.root)
    assert info["kind"] == "dataset" and (info["category"], info["l"], info["shapes"]) == ("table", 32, 6)
    assert sum(info["splits"].values()) == 6 and set(info["splits"]) == {"train", "test"}
    assert info_lines(info)[0].startswith(f"{prepared_tables.root}: prepared data set: table, l = 32, 6 shapes (")
    raw = describe(prepared_tables.root.parent / "raw")
    assert (raw["kind"], raw["shapes"], raw["category"]) == ("raw", 6, "table")
    assert info_lines(raw)[0] == f"{prepared_tables.root.parent / 'raw'}: raw shapes: 6 table shapes"


def _textured_result(name: str) -> TexturedShape:
    """A textured result of two boxes (one material each), as the samplers return them."""
    box = template_box("chair", l=8)
    atlas = np.full((24, 32, 4), 200, np.uint8)
    parts = {part: box_part_mesh(box.vertices + [k, 0, 0], atlas, box, part) for k, part in enumerate(("back", "seat"))}
    return TexturedShape(name, parts, {"parts": {}}, {})


@pytest.fixture(scope="module")
def results_folder(run_parent) -> Path:
    """OUT of texturing a shape twice, written by the result writer."""
    out = run_parent.parent / "textured"
    names = ["chair_00003_0", "chair_00003_1"]
    for name in names:
        write_textured(out / name, _textured_result(name), views=1, size=32)
    write_gallery(out, "textures", [gallery_item(name) for name in names])
    write_summary(
        out, {"workdir": str(run_parent / "run"), "shape": "raw/chair_00003", "num": 2, "seed": 0, "results": names}
    )
    return out


def test_info_on_results(results_folder, run_parent):
    info = describe(results_folder)
    assert (info["kind"], info["what"], info["results"]) == ("results", "textures", 2)
    assert info["run"] == str(run_parent / "run") and info["gallery"]
    assert info_lines(info)[0] == f"{results_folder}: results: 2 textures of chair_00003, from the run {info['run']}"


def test_info_on_a_demo_output_describes_each_thing_in_it(run_parent, prepared_tables, results_folder, tmp_path):
    demo = tmp_path / "out"
    shutil.copytree(run_parent / "run", demo / "run")
    shutil.copytree(prepared_tables.root, demo / "dataset")
    shutil.copytree(results_folder, demo / "textured")
    (demo / "notes").mkdir()
    info = describe(demo)
    assert info["kind"] == "demo"
    kinds = {child["name"]: child["kind"] for child in info["children"]}
    assert kinds == {"dataset": "dataset", "notes": None, "run": "run", "textured": "results"}
    lines = info_lines(info)
    assert lines[0] == f"{demo}: demo output: category not recorded"
    assert any(line.split()[:3] == ["run/", "run", "folder:"] for line in lines)
    assert any(line.split() == ["notes/", "a", "folder", "tmnet", "did", "not", "write"] for line in lines)


def test_info_on_the_shipped_runs_demo_output(prepared_tables, results_folder, tmp_path):
    """`tmnet demo` on a shipped run keeps no run folder in its OUT: its summary.json says it is a demo."""
    demo = tmp_path / "out"
    shutil.copytree(prepared_tables.root, demo / "dataset")
    shutil.copytree(results_folder, demo / "generated")
    summary = {"out": str(demo), "run": "demo-chair", "workdir": "/x/demo_chair", "category": "table"}
    atomic_write_json(demo / "summary.json", summary | {"gallery": str(demo / "index.html"), "total_seconds": 88.0})
    info = describe(demo)
    assert info["kind"] == "demo" and info["run"] == "demo-chair"
    assert info_lines(info)[0] == f"{demo}: demo output: table, the shipped run demo-chair, 88 s in all"
    assert {c["name"]: c["kind"] for c in info["children"]}["generated"] == "results"


def test_info_on_another_folder_is_one_line_with_a_hint(run_parent, tmp_path):
    rc, lines = run_cli("info", run_parent)
    assert rc == 2 and lines == [f"tmnet: error: {run_parent}: not a run folder; did you mean {run_parent / 'run'}?"]
    (tmp_path / "empty").mkdir()
    rc, lines = run_cli("info", tmp_path / "empty")
    assert rc == 2 and lines == [
        f"tmnet: error: {tmp_path / 'empty'}: not a run, data set, raw shapes, results or demo folder"
    ]
    rc, lines = run_cli("info", tmp_path / "missing")
    assert rc == 2 and lines == [f"tmnet: error: {tmp_path / 'missing'}: no such folder"]


@pytest.mark.slow  # starts a tmnet process
def test_a_command_given_the_folder_above_a_run_names_the_run(run_parent, tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "tmnet_jax.cli", "generate", "--workdir", str(run_parent), "--num", "1"]
        + ["--out", str(tmp_path / "out"), "--geometry-only", "--quiet"],
        capture_output=True,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"tmnet: error: {run_parent}: not a run folder; did you mean {run_parent / 'run'}?"
    ]


def test_a_shape_of_another_category_or_atlas_size_is_named(run_parent, prepared_tables, tmp_path, capsys):
    """A chair given to a table run says it is a chair; a data set prepared at another l than the run says so
    (instead of writing atlases of the data set's size from the run's TextureVAE)."""
    from tmnet_jax.data.procedural.synth import synthesize

    run = run_parent / "run"
    (chair,) = synthesize("chair", 1, 0, tmp_path / "raw", indices=[3])
    args = ["--num", "1", "--views", "1", "--size", "32", "--quiet"]
    assert main(["texture", "--workdir", str(run), "--shape", str(chair), "--out", str(tmp_path / "t")] + args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"tmnet: error: {chair}: a chair shape (its files are chair parts), not a table"]
    assert not (tmp_path / "t").exists()
    other = tmp_path / "data64"
    shutil.copytree(prepared_tables.root, other)
    manifest = json.loads((other / "manifest.json").read_text())
    atomic_write_json(other / "manifest.json", manifest | {"l": 64})
    a, b = (str(other / "shapes" / n) for n in prepared_tables.shapes[:2])
    interpolate = [
        "interpolate",
        "--workdir",
        str(run),
        "--a",
        a,
        "--b",
        b,
        "--steps",
        "2",
        "--out",
        str(tmp_path / "i"),
    ]
    assert main(interpolate + args[2:]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"tmnet: error: {a}: prepared at l = 64, but {run} was trained at l = 32; prepare the shapes again with "
        "`tmnet data prepare ... --l 32`"
    ]


@pytest.mark.slow  # starts a tmnet process
def test_a_reader_that_leaves_early_is_not_an_error(run_parent):
    """`tmnet info RUN | true`: the pipe is closed before tmnet writes (as `| head` does midway)."""
    proc = subprocess.Popen(
        ["/bin/sh", "-c", f"{sys.executable} -m tmnet_jax.cli info {run_parent / 'run'} | true"],
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, JAX_PLATFORMS="cpu"),
    )
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0 and "Broken pipe" not in err and "error" not in err, err


def test_train_and_plot_given_the_folder_above_a_run_name_the_run(run_parent, prepared_tables, capsys):
    """Neither writes anything into the folder above the run (train would otherwise start a new run there)."""
    before = sorted(p.name for p in run_parent.iterdir())
    train = ["train", "sp-vae", "--config", "tiny_table", "--data", str(prepared_tables.root)]
    for args in (train + ["--workdir", str(run_parent), "--quiet"], ["plot", str(run_parent)]):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"tmnet: error: {run_parent}: not a run folder; did you mean {run_parent / 'run'}?"], args
    assert sorted(p.name for p in run_parent.iterdir()) == before
