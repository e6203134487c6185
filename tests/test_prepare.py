"""`tmnet data prepare` on procedural shapes: format, bad inputs, resume after kill -9."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.data.prepare import PrepareConfig, prepare, split_of
from tmnet_jax.data.procedural.synth import synthesize
from tmnet_jax.geometry.acap import FeatureNormalizer
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.registration import RegistrationConfig

FAST = PrepareConfig("table", registration=RegistrationConfig(iterations=8), bake=BakeConfig(l=32))


@pytest.fixture(scope="module")
def raw_tables(tmp_path_factory):
    raw = tmp_path_factory.mktemp("raw")
    synthesize("table", 4, 3, raw)
    return raw


@pytest.mark.slow
def test_prepare_writes_a_complete_dataset(raw_tables, tmp_path):
    result = prepare(raw_tables, tmp_path / "ds", FAST)
    assert result["done"] == 4 and not result["failed"]
    ds = Dataset.open(tmp_path / "ds")
    assert ds.category == "table" and ds.l == 32 and len(ds.shapes) == 4
    assert ds.manifest["template"] == {"grid": [20, 20, 20], "vertices": 2168, "triangles": 4332}
    for name in ds.shapes:
        assert split_of(name, 0.1, 0) in ("train", "test") and name in ds.split(split_of(name, 0.1, 0))
    feats = []
    for name in ds.shapes:
        g = ds.geometry(name)
        assert (
            g["vertices"].shape == (9, 2168, 3)
            and g["features"].shape == (9, 2168, 9)
            and g["structure"].shape == (9, 27)
        )
        assert g["exists"][0] == 1 and list(g["part_names"])[:2] == ["surface", "left_leg1"]
        for i in np.flatnonzero(g["exists"]):
            part = ds.parts[i]
            atlas = ds.atlas(name, part)
            assert atlas.shape == (96, 128, 4) and atlas[..., 3].max() == 255
        assert not g["features"][g["exists"] == 0].any()
        if name in ds.split("train") or not ds.split("train"):
            feats.append(g["features"][g["exists"] == 1])
    # the normalisation ranges are those of the training split
    assert ds.normalizer == FeatureNormalizer.fit([f.reshape(-1, 9).astype(np.float64) for f in feats]) or np.allclose(
        list(ds.normalizer.to_dict().values()),
        list(FeatureNormalizer.fit([f.reshape(-1, 9) for f in feats]).to_dict().values()),
        atol=1e-5,
    )
    info = ds.info()
    assert info["shapes"] == 4 and info["part_counts"]["surface"] == 4
    # the manifest keeps the raw folder: where `tmnet eval` finds the ground-truth meshes
    assert ds.manifest["raw"] == str(raw_tables.resolve()) and ds.raw_folder() == raw_tables.resolve()
    assert ds.raw_folder(tmp_path) == tmp_path
    with pytest.raises(DatasetError, match="--reference RAW"):
        ds.raw_folder(tmp_path / "moved")
    # a second run does nothing
    again = prepare(raw_tables, tmp_path / "ds", FAST)
    assert again["new"] == 0 and again["skipped"] == 4


def _bad_raw(raw, tmp_path):
    """Two good shapes and one of each kind of bad input."""
    bad = tmp_path / "bad_raw"
    bad.mkdir()
    for name in ("table_00000", "table_00001"):
        os.symlink(raw / name, bad / name)
    corrupt = bad / "corrupt_obj"
    corrupt.mkdir()
    (corrupt / "surface.obj").write_text("v 0 0 0\nv 1 0\nf 1 2 3\nthis is not obj\n")
    nan = bad / "nan_vertex"
    nan.mkdir()
    (nan / "surface.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    missing = bad / "missing_surface"
    missing.mkdir()
    (missing / "left_leg1.obj").write_text((raw / "table_00000" / "left_leg1.obj").read_text())
    texture = bad / "unreadable_texture"
    texture.mkdir()
    for f in (raw / "table_00001").iterdir():
        (texture / f.name).write_bytes(f.read_bytes())
    (texture / "surface_surface.png").write_bytes(b"\x89PNG not really")
    return bad


def test_bad_shapes_are_skipped_and_reported(raw_tables, tmp_path):
    bad = _bad_raw(raw_tables, tmp_path)
    with pytest.warns(UserWarning, match="surface_surface.png.* unreadable"):
        result = prepare(bad, tmp_path / "ds", FAST)
    reasons = {f["name"]: f["reason"] for f in result["failed"]}
    assert set(reasons) == {"corrupt_obj", "nan_vertex", "missing_surface"}
    assert "surface.obj" in reasons["corrupt_obj"]
    assert "NaN" in reasons["nan_vertex"] and "surface.obj" in reasons["nan_vertex"]
    assert "seed part 'surface'" in reasons["missing_surface"]
    ds = Dataset.open(tmp_path / "ds")
    # an unreadable texture image falls back to the material color; the shape is kept
    assert set(ds.shapes) == {"table_00000", "table_00001", "unreadable_texture"}
    report = json.loads((tmp_path / "ds" / "report.json").read_text())
    assert {f["name"] for f in report["failed"]} == set(reasons)


def test_dataset_errors(tmp_path):
    with pytest.raises(DatasetError, match="not a prepared data set"):
        Dataset.open(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format_version": 99}')
    with pytest.raises(DatasetError, match="format version 99"):
        Dataset.open(tmp_path)


@pytest.mark.slow
def test_resume_after_kill_9(tmp_path):
    raw = tmp_path / "raw"
    synthesize("table", 5, 8, raw)
    out = tmp_path / "ds"
    cmd = [
        sys.executable,
        "-m",
        "tmnet_jax.cli",
        "data",
        "prepare",
        str(raw),
        "--category",
        "table",
        "--out",
        str(out),
        "--l",
        "32",
        "--iterations",
        "10",
        "--quiet",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and not any((out / "shapes").glob("table_*/geometry.npz")):
        time.sleep(0.05)
    time.sleep(0.3)  # kill somewhere inside the next shape
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    ds = Dataset.open(out)  # valid at once: the manifest only lists complete shapes
    done_before = ds.shapes
    assert 1 <= len(done_before) < 5
    for name in done_before:
        ds.geometry(name)
    finished = subprocess.run(cmd, capture_output=True, text=True)
    assert finished.returncode == 0, finished.stderr
    ds = Dataset.open(out)
    assert len(ds.shapes) == 5
    assert f"{len(done_before)} already done" in finished.stdout
    assert not [
        p for p in (out / "shapes").iterdir() if not (p / "geometry.npz").exists() and not p.name.startswith(".")
    ]
