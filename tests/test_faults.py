"""Fault injection with real files: mismatched and damaged resumes, rejected configs, one-line errors on bad
input, shared outputs (umask, locks, temporary names) and killed workers. Archives: test_faults_archives.py;
checkpoints: test_faults_checkpoints.py; reader fuzzing: test_fuzz_readers.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from cli_run import run_cli

from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.data.prepare import PrepareConfig, prepare
from tmnet_jax.data.procedural.synth import synthesize
from tmnet_jax.fileio import FolderBusyError, FolderLock, atomic_write_bytes, atomic_write_json
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.registration import RegistrationConfig
from tmnet_jax.resume import ResumeMismatchError
from tmnet_jax.runs.config import ConfigError
from tmnet_jax.runs.encoded import encoded_settings, write_encoded_shape
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.workers import process_map

FAST = PrepareConfig("table", registration=RegistrationConfig(iterations=4), bake=BakeConfig(l=16))
CLI = [sys.executable, "-m", "tmnet_jax.cli"]


def flip_bit(path: Path, where: float = 0.5) -> None:
    """Flip one bit of a file in place (at a fraction `where` of its length)."""
    data = bytearray(path.read_bytes())
    data[int(len(data) * where)] ^= 0x10
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def raw(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("faults") / "raw"
    synthesize("table", 3, 5, out)
    return out


# -- 1. resumes that do not trust the disk --------------------------------------------------------------
def test_prepare_refuses_other_settings_and_redo_rebuilds(raw, tmp_path):
    out = tmp_path / "ds"
    prepare(raw, out, FAST)
    manifest = (out / "manifest.json").read_text()
    other = PrepareConfig("table", registration=RegistrationConfig(iterations=4), bake=BakeConfig(l=32))
    with pytest.raises(ResumeMismatchError, match=r"bake\.l: 16 -> 32.*--redo"):
        prepare(raw, out, other)
    assert (out / "manifest.json").read_text() == manifest  # nothing was relabelled
    rc, lines = run_cli("data", "prepare", raw, "--category", "table", "--out", out, "--l", "32", "--iterations", "4")
    assert rc == 2 and len(lines) == 1 and "bake.l: 16 -> 32" in lines[0]
    rc, lines = run_cli("data", "prepare", raw, "--category", "chair", "--out", out, "--l", "16", "--iterations", "4")
    assert rc == 2 and "category: 'table' -> 'chair'" in lines[0]

    result = prepare(raw, out, other, redo=True)
    assert result["new"] == 3 and set(result["redone"]) == {p.name for p in raw.glob("table_*")}
    assert all(why == "written with other settings" for why in result["redone"].values())
    ds = Dataset.open(out)
    assert ds.l == 32 and all(ds.atlas(s, "surface").shape == (96, 128, 4) for s in ds.shapes)


def test_prepare_redoes_a_damaged_shape(raw, tmp_path):
    out = tmp_path / "ds"
    prepare(raw, out, FAST)
    shapes = sorted(p.name for p in (out / "shapes").iterdir())
    atlas = out / "shapes" / shapes[0] / "atlas_surface.png"
    atlas.write_bytes(atlas.read_bytes()[:100])  # truncated
    flip_bit(out / "shapes" / shapes[1] / "geometry.npz")  # one bit
    kept = out / "shapes" / shapes[2] / "geometry.npz"
    mtime = kept.stat().st_mtime_ns
    result = prepare(raw, out, FAST)
    assert result["redone"] == {
        shapes[0]: f"{atlas} fails its checksum",
        shapes[1]: f"{out / 'shapes' / shapes[1] / 'geometry.npz'} fails its checksum",
    }
    assert result["new"] == 2 and result["skipped"] == 1 and kept.stat().st_mtime_ns == mtime
    ds = Dataset.open(out)
    assert ds.atlas(shapes[0], "surface").shape == (48, 64, 4) and ds.geometry(shapes[1])["exists"][0] == 1
    assert json.loads((out / "report.json").read_text())["redone"] == result["redone"]


def test_synth_refuses_another_seed_and_rewrites_a_damaged_shape(tmp_path):
    out = tmp_path / "raw"
    synthesize("chair", 2, 0, out)
    with pytest.raises(ResumeMismatchError, match=r"seed: 0 -> 1"):
        synthesize("chair", 2, 1, out)
    rc, lines = run_cli("data", "synth", "--category", "chair", "--num", "2", "--seed", "1", "--out", out)
    assert rc == 2 and len(lines) == 1 and "seed: 0 -> 1" in lines[0]
    obj = out / "chair_00001" / "seat.obj"
    good = obj.read_bytes()
    obj.write_bytes(good[: len(good) // 2])
    untouched = (out / "chair_00000" / "shape.json").stat().st_mtime_ns
    synthesize("chair", 2, 0, out)
    assert obj.read_bytes() == good and (out / "chair_00000" / "shape.json").stat().st_mtime_ns == untouched
    synthesize("chair", 2, 1, out, redo=True)
    assert json.loads((out / "chair_00000" / "shape.json").read_text())["seed"] == 1


def test_a_run_refuses_another_dataset(raw, prepared_tables, micro_config_file, tmp_path):
    other = tmp_path / "other"
    prepare(raw, other, PrepareConfig("table", registration=RegistrationConfig(iterations=4), bake=BakeConfig(l=32)))
    run = tmp_path / "run"
    RunLayout(run).bind_dataset(prepared_tables)
    flags = ["--config", micro_config_file, "--workdir", run, "--quiet"]
    rc, lines = run_cli("train", "sp-vae", "--data", other, *flags)
    assert rc == 2 and len(lines) == 1
    assert f"trained on the data set {prepared_tables.root.resolve()}" in lines[0] and "--allow-other-data" in lines[0]
    # asked for: the binding moves on (and the stage then needs its PartVAE latents, which this run lacks)
    rc, lines = run_cli("train", "sp-vae", "--data", other, *flags, "--allow-other-data")
    assert rc == 2 and "train the PartVAEs first" in lines[-1]
    record = json.loads((run / "dataset.json").read_text())
    assert record["root"] == str(other.resolve()) and record["previous"]["root"] == str(prepared_tables.root.resolve())


def test_import_tmnet_refuses_another_patch_size_and_rewrites_damage(prepared_tables, tmp_path):
    from tmnet_jax.data.importers.tmnet_layout import export_tmnet, import_tmnet
    from tmnet_jax.geometry.box import template_box

    order = np.arange(2168)[::-1].copy()
    src, out = tmp_path / "theirs", tmp_path / "imported"
    export_tmnet(prepared_tables, src, order)
    template = template_box("table", l=32).vertices[order]
    assert import_tmnet(src, "table", template, out, l=32)["done"] == len(prepared_tables.shapes)
    assert Dataset.open(out).l == 32  # the manifest records the imported patch size
    with pytest.raises(ResumeMismatchError, match=r"bake\.l: 32 -> 16"):
        import_tmnet(src, "table", template, out, l=16)
    shape = prepared_tables.shapes[0]
    atlas = out / "shapes" / shape / "atlas_surface.png"
    atlas.write_bytes(atlas.read_bytes()[:50])
    import_tmnet(src, "table", template, out, l=32)
    assert Dataset.open(out).atlas(shape, "surface").shape == (96, 128, 4)


def test_encoded_maps_are_redone_when_damaged(tmp_path):
    rng = np.random.default_rng(0)
    maps = {"top": rng.integers(0, 64, (2, 24, 4)), "bottom": rng.integers(0, 64, (2, 48, 8))}
    args = (np.arange(2), maps, rng.random((2, 8)), 7)
    write_encoded_shape(tmp_path, "a", *args, settings="abc")
    assert encoded_settings(tmp_path, "a") == "abc"
    path = tmp_path / "a.npz"
    good = path.read_bytes()
    flip_bit(path, 0.3)
    assert encoded_settings(tmp_path, "a") is None  # the zip CRC-32 catches one bit
    path.write_bytes(good[: len(good) // 2])
    assert encoded_settings(tmp_path, "a") is None
    assert encoded_settings(tmp_path, "missing") is None


# -- 4. configs are validated before anything is written ------------------------------------------------
@pytest.mark.parametrize(
    "assignment, message",
    [
        ("texture_train.steps=0", "texture_train.steps: must be at least 1, got 0"),
        ("texture_train.batch_size=-2", "texture_train.batch_size: must be at least 1"),
        ("texture_train.checkpoint_every=0", "texture_train.checkpoint_every: must be at least 1"),
        ("texture_vae.n_codes=0", "texture_vae.n_codes: must be from 2 to 32767"),
        ("texture_optimizer.learning_rate=nan", "texture_optimizer.learning_rate: expected a finite number"),
        ("texture_vae.hidden=()", "texture_vae.hidden: must be a non-empty list"),
        ("prior_top.n_head=5", "n_head = 5"),
        ("l=36", "l: 36 px patches do not divide"),
    ],
)
def test_a_rejected_set_writes_nothing(assignment, message, prepared_tables, micro_config_file, tmp_path):
    run = tmp_path / "run"
    argv = ["train", "texture-vae", "--config", micro_config_file, "--data", prepared_tables.root, "--workdir", run]
    rc, lines = run_cli(*argv, "--set", assignment, "--quiet")
    assert rc == 2 and len(lines) == 1 and message in lines[0], lines
    assert not (run / "texture_vae" / "config.json").exists()


@pytest.mark.parametrize(
    "assignment, message",
    [
        ("texture_vae.channels=3", "RGBA textures (4 channels) but the config's texture_vae.channels is 3"),
        ("category=car", "a table data set but the config's category is car"),
    ],
)
def test_a_data_set_of_other_textures_or_category_trains_nothing(
    assignment, message, prepared_tables, micro_config_file, tmp_path
):
    """An RGBA data set under an RGB config (or a table data set under a car config): `train all` stops at its
    first stage with one line naming the data set and both values, and no stage has started."""
    run = tmp_path / "run"
    argv = ["train", "all", "--config", micro_config_file, "--data", prepared_tables.root, "--workdir", run]
    rc, lines = run_cli(*argv, "--set", assignment, "--quiet")
    assert rc == 2 and len(lines) == 1 and message in lines[0] and str(prepared_tables.root) in lines[0], lines
    assert not run.exists() or not any(p.name == "config.json" for p in run.rglob("*"))


def test_a_damaged_stage_config_is_one_error(tmp_path):
    layout = RunLayout(tmp_path)
    layout.config_path("sp_vae").parent.mkdir(parents=True)
    for text, message in [
        ('{"l": "big"}', "l: expected an integer"),
        ('{"texture_train": 3}', "texture_train: expected a group"),
        ('{"texture_train": {"steps": -1}}', "texture_train.steps: must be at least 1"),
        ("[1]", "expected a config object"),
        ("{", "not valid JSON"),
    ]:
        layout.config_path("sp_vae").write_text(text)
        with pytest.raises(ConfigError, match=message):
            layout.read_stage_config("sp_vae")


# -- 5. every user error is one line ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def junk(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("junk")
    (root / "afile").write_text("not a folder")
    (root / "c.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    manifests = {
        "list": "[1, 2]",
        "nokeys": '{"format_version": 1, "category": "chair"}',
        "escape": json.dumps(
            {
                "format_version": 1,
                "category": "table",
                "parts": ["surface"],
                "l": 16,
                "channels": 4,
                "splits": {"train": ["../../etc"], "test": []},
                "ranges": {"rot_min": 0, "rot_max": 1, "scale_min": 0, "scale_max": 1},
                "template": {"vertices": 8},
            }
        ),
        "nan": '{"format_version": 1, "category": "table", "parts": ["surface"], "l": 16, "channels": 4, "splits": '
        '{"train": [], '
        '"test": []}, "ranges": {"rot_min": NaN, "rot_max": 1, "scale_min": 0, "scale_max": 1}, "template": '
        '{"vertices": 8}}',
        "binary": "\udcff",
    }
    for name, text in manifests.items():
        (root / name).mkdir()
        (root / name / "manifest.json").write_bytes(text.encode("utf-8", "surrogateescape"))
    return root


BAD_COMMANDS = [
    ("render", "{j}/missing.obj", "--out", "{j}/r"),
    ("render", "{j}/c.obj", "--size", "100000", "--out", "{j}/r"),
    ("render", "{j}/c.obj", "--views", "0", "--out", "{j}/r"),
    ("render", "{j}/c.obj", "--views", "1", "--size", "16", "--out", "{j}/afile"),
    ("render", "{j}/c.obj", "--views", "1", "--size", "16", "--out", "{j}/afile/sub"),
    ("register", "{j}/c.obj", "--out", "{j}/box.xyz"),
    ("register", "{j}/c.obj", "--out", "{j}/afile/box.obj"),
    ("register", "{j}/c.obj", "--out", "{j}/b.obj", "--json", "{j}/b.txt"),
    ("register", "{j}/missing.obj", "--out", "{j}/b.obj"),
    ("represent", "{j}/missing", "--category", "chair", "--out", "{j}/o", "--quiet"),
    ("eval", "representation", "{j}/c.obj", "--json", "{j}/afile/x.json"),
    ("data", "info", "{j}/list"),
    ("data", "info", "{j}/nokeys"),
    ("data", "info", "{j}/escape"),
    ("data", "info", "{j}/nan"),
    ("data", "info", "{j}/binary"),
    ("data", "info", "{j}/nothing"),
    ("data", "prepare", "{j}/noraw", "--category", "chair", "--out", "{j}/p"),
    ("data", "prepare", "{j}", "--category", "sofa", "--out", "{j}/p"),
    ("data", "prepare", "{j}", "--category", "chair", "--out", "{j}/p", "--l", "100000"),
    ("data", "prepare", "{j}", "--category", "chair", "--out", "{j}/p", "--test-fraction", "nan"),
    ("data", "prepare", "{j}", "--category", "chair", "--out", "{j}/p", "--workers", "0"),
    ("data", "synth", "--category", "chair", "--num", "0", "--out", "{j}/s"),
    ("data", "synth", "--category", "chair", "--num", "1", "--seed", "-1", "--out", "{j}/s"),
    ("data", "synth", "--category", "chair", "--num", "1", "--out", "{j}/afile"),
    ("data", "import-tmnet", "{j}/nosrc", "--category", "chair", "--template", "{j}/c.obj", "--out", "{j}/t"),
    ("data", "import-tmnet", "{j}", "--category", "chair", "--template", "{j}/afile", "--out", "{j}/t"),
    ("train", "texture-vae", "--config", "tiny", "--data", "{j}/nothing", "--workdir", "{j}/w"),
    ("train", "texture-vae", "--config", "nosuch", "--data", "{j}/nothing", "--workdir", "{j}/w"),
    ("train", "texture-vae", "--config", "{j}/afile", "--data", "{j}/nothing", "--workdir", "{j}/w"),
    ("train", "texture-vae", "--config", "tiny", "--data", "{j}/list", "--workdir", "{j}/w", "--set", "x=1"),
    ("train", "texture-vae", "--config", "tiny", "--data", "{j}/list", "--workdir", "{j}/w", "--devices", "0"),
    ("generate", "--workdir", "{j}/nothing", "--out", "{j}/g"),
    ("generate", "--workdir", "{j}/nothing", "--out", "{j}/g", "--num", "0"),
    ("generate", "--workdir", "{j}/nothing", "--out", "{j}/g", "--temperature", "inf"),
    ("eval", "--workdir", "{j}/nothing", "--data", "{j}/escape"),
    ("encode", "--workdir", "{j}/nothing", "--data", "{j}/nothing"),
    ("demo", "--train", "--out", "{j}/afile", "--shapes", "1"),
    ("demo", "--out", "{j}/d", "--shapes", "5"),  # --train's option: the shipped run is trained already
    ("demo", "--out", "{j}/d", "--run", "{j}/nothing"),
]


@pytest.mark.parametrize("argv", BAD_COMMANDS, ids=lambda a: " ".join(a).replace("{j}/", ""))
def test_bad_input_is_one_line(argv, junk):
    rc, lines = run_cli(*[a.format(j=junk) for a in argv])
    assert rc == 2 and len(lines) == 1, lines
    assert lines[0].startswith(("tmnet: error: ", "tmnet: skipped ")) or " error: " in lines[0], lines


def test_reports_are_strict_json(tmp_path):
    atomic_write_json(tmp_path / "r.json", {"ssim": float("nan"), "rows": [float("inf"), 1.5], "n": 2})

    def refuse(constant):
        raise AssertionError(f"non-standard JSON constant {constant}")

    assert json.loads((tmp_path / "r.json").read_text(), parse_constant=refuse) == {
        "ssim": None,
        "rows": [None, 1.5],
        "n": 2,
    }


def test_data_info_rejects_a_damaged_report(raw, tmp_path):
    prepare(raw, tmp_path / "ds", FAST)
    for text in ("{", '{"failed": 3}', "[]"):
        (tmp_path / "ds" / "report.json").write_text(text)
        with pytest.raises(DatasetError, match="report.json"):
            Dataset.open(tmp_path / "ds").info()


# -- 6. shared outputs ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_outputs_respect_the_umask(raw, tmp_path):
    out = tmp_path / "shared"
    script = (
        f"umask 002 && {' '.join(CLI)} data prepare {raw} --category table --out {out} --l 16 --iterations 4 --quiet"
    )
    subprocess.run(["sh", "-c", script], check=True, capture_output=True)
    modes = {p.relative_to(out): p.stat().st_mode & 0o777 for p in [out, *out.rglob("*")]}
    assert {m for p, m in modes.items() if (out / p).is_dir()} == {0o775}
    assert {m for p, m in modes.items() if (out / p).is_file()} == {0o664}


def test_a_second_writer_is_refused(raw, prepared_tables, micro_config_file, tmp_path):
    out = tmp_path / "ds"
    with FolderLock(out, "data set"):
        busy = subprocess.run(
            [*CLI, "data", "prepare", str(raw), "--category", "table", "--out", str(out), "--quiet"],
            capture_output=True,
            text=True,
        )
        run = tmp_path / "run"
        with FolderLock(run, "run folder"):
            train = subprocess.run(
                [*CLI, "train", "texture-vae", "--config", str(micro_config_file), "--data", str(prepared_tables.root)]
                + ["--workdir", str(run), "--quiet"],
                capture_output=True,
                text=True,
            )
    assert busy.returncode == 2 and busy.stderr.strip().splitlines() == [
        f"tmnet: error: {out}: another tmnet process (pid {os.getpid()}) is writing this data set; wait for it to "
        "finish or use another folder"
    ]
    assert train.returncode == 2 and "is writing this run folder" in train.stderr
    assert not (out / "shapes").exists() and not (run / "texture_vae").exists()


def test_a_lock_dies_with_its_holder(tmp_path):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"from tmnet_jax.fileio import FolderLock; import time; FolderLock({str(tmp_path)!r})"
            ".__enter__(); print('locked', flush=True); time.sleep(60)",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert holder.stdout.readline().strip() == "locked"
    with pytest.raises(FolderBusyError, match=f"pid {holder.pid}"):
        with FolderLock(tmp_path):
            pass
    holder.kill()
    holder.wait()
    with FolderLock(tmp_path):  # kill -9 released it: no stale lock to clean up by hand
        pass


def test_atomic_writes_of_one_file_never_clash(tmp_path):
    path = tmp_path / "metrics.jsonl"
    payloads = [bytes([i]) * 200_000 for i in range(8)]
    errors = []

    def write(data):
        try:
            for _ in range(20):
                atomic_write_bytes(path, data)
        except Exception as exc:  # noqa: BLE001 - collected and asserted below
            errors.append(exc)

    threads = [threading.Thread(target=write, args=(p,)) for p in payloads]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and path.read_bytes() in payloads
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.jsonl"]  # no temporary file left behind


# -- 7. a killed worker costs only its shape --------------------------------------------------------------
def square_or_die(x: int) -> int:
    """A worker task for process_map: kills its own process (kill -9) on 3."""
    if x == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    if x == 5:
        raise ValueError("five")
    return x * x


def test_process_map_survives_a_killed_worker():
    results = sorted(process_map(square_or_die, [(i,) for i in range(8)], 2))
    assert results == [
        (0, 0, None),
        (1, 1, None),
        (2, 4, None),
        (3, None, "worker process killed by SIGKILL"),
        (4, 16, None),
        (5, None, "ValueError: five"),
        (6, 36, None),
        (7, 49, None),
    ]


def _children(pid: int) -> list[int]:
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            cmdline = (stat.parent / "cmdline").read_bytes()
        except OSError:
            continue
        if int(fields[1]) == pid and b"spawn_main" in cmdline:
            found.append(int(stat.parent.name))
    return found


@pytest.mark.slow
def test_kill_9_of_a_prepare_worker(tmp_path):
    raw = tmp_path / "raw"
    synthesize("table", 4, 9, raw)
    out = tmp_path / "ds"
    cmd = [*CLI, "data", "prepare", str(raw), "--category", "table", "--out", str(out), "--l", "16"]
    proc = subprocess.Popen([*cmd, "--iterations", "4", "--workers", "2", "--quiet"], stderr=subprocess.PIPE, text=True)
    deadline, victim = time.time() + 60, None
    while victim is None and time.time() < deadline:
        workers = _children(proc.pid)
        victim = workers[0] if workers else None
        time.sleep(0.01)
    assert victim is not None, "no worker process appeared"
    os.kill(victim, signal.SIGKILL)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 0, stderr
    report = json.loads((out / "report.json").read_text())
    assert [f["reason"] for f in report["failed"]] == ["worker process killed by SIGKILL"]
    assert report["done"] == 3 and len(Dataset.open(out).shapes) == 3
    assert f"skipped {report['failed'][0]['name']}: worker process killed by SIGKILL" in stderr
    # the next run prepares the shape the killed worker held
    again = subprocess.run([*cmd, "--iterations", "4", "--quiet"], capture_output=True, text=True)
    assert again.returncode == 0 and len(Dataset.open(out).shapes) == 4
