"""`tmnet data prepare --shard K/N` and `tmnet data merge`: four shards merged are the data set one prepare
writes (manifest, shapes, file bytes); shard membership; and the refusals, on real prepared folders."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from cli_run import run_cli

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.merge import MergeError, merge
from tmnet_jax.data.prepare import PrepareConfig, prepare, raw_shapes, shard_of
from tmnet_jax.data.procedural.synth import synthesize
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.registration import RegistrationConfig
from tmnet_jax.resume import ResumeMismatchError

FAST = PrepareConfig("table", test_fraction=0.25, registration=RegistrationConfig(iterations=2), bake=BakeConfig(l=8))
FLAGS = ["--category", "table", "--test-fraction", "0.25", "--iterations", "2", "--l", "8", "--quiet"]


def digests(folder: Path) -> dict[str, str]:
    """{file name: sha256} of a shape folder."""
    return {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted(folder.iterdir())}


def manifest(folder: Path) -> dict:
    return json.loads((folder / "manifest.json").read_text())


@pytest.fixture(scope="module")
def prepared(tmp_path_factory) -> dict:
    """RAW (7 procedural tables and one broken shape), its unsharded data set and its 4 shards."""
    root = tmp_path_factory.mktemp("shards")
    synthesize("table", 7, 5, root / "raw")
    (root / "raw" / "broken").mkdir()
    (root / "raw" / "broken" / "surface.obj").write_text("v 0 0 0\nv 1 0\nf 1 2 3\n")
    prepare(root / "raw", root / "whole", FAST)
    shards = [root / f"shard_{k}" for k in range(4)]
    for k, folder in enumerate(shards):
        prepare(root / "raw", folder, FAST, shard=(k, 4))
    return {"raw": root / "raw", "whole": root / "whole", "shards": shards}


def copies(prepared, tmp_path) -> list[Path]:
    """Copies of the 4 shards under tmp_path (for the tests that damage or change them)."""
    return [Path(shutil.copytree(s, tmp_path / s.name, symlinks=True)) for s in prepared["shards"]]


@pytest.mark.slow
def test_four_shards_merged_are_one_prepare(prepared, tmp_path):
    whole, shards, out = prepared["whole"], prepared["shards"], tmp_path / "merged"
    result = merge(shards, out)
    # the shards' own manifests have other splits and ranges (shard 0 holds one test shape and no train
    # split): the merged ones are computed again over all shapes
    assert any(manifest(s)["ranges"] != manifest(whole)["ranges"] for s in shards)
    assert [manifest(s)["shard"] for s in shards] == [[k, 4] for k in range(4)]
    assert manifest(out) == manifest(whole) and "shard" not in manifest(out)
    ds = Dataset.open(out)
    assert ds.shapes == Dataset.open(whole).shapes and len(ds.shapes) == 7 and ds.split("train") and ds.split("test")
    assert sorted(p.name for p in (out / "shapes").iterdir()) == ds.shapes
    files = sum(len(list((out / "shapes" / name).iterdir())) for name in ds.shapes)
    split = {"train": len(ds.split("train")), "test": len(ds.split("test"))}
    assert result == {"shapes": 7, **split, "failed": 1, "linked": files, "copied": 0}
    for name in ds.shapes:
        mine, theirs = digests(out / "shapes" / name), digests(whole / "shapes" / name)
        # geometry.npz and the atlases are byte-identical; summary.json differs only in its timings
        assert mine.keys() == theirs.keys() and {k for k in mine if mine[k] != theirs[k]} <= {"summary.json"}
        summaries = [json.loads((d / "shapes" / name / "summary.json").read_text()) for d in (out, whole)]
        for summary in summaries:
            del summary["seconds"]
        assert summaries[0] == summaries[1]
        assert ds.geometry(name)["exists"][0] == 1 and ds.atlas(name, "surface").shape == (24, 32, 4)
    # the shards' failures are merged into the report
    report, alone = (json.loads((d / "report.json").read_text()) for d in (out, whole))
    assert report["failed"] == alone["failed"] and [f["name"] for f in report["failed"]] == ["broken"]
    assert report["done"] == 7 and report["merged_from"] == [str(s.resolve()) for s in shards]
    # on one file system the shape files are hard links to the shards' (no copy)
    name = ds.shapes[0]
    owner = next(s for s in shards if name in Dataset.open(s).shapes)
    assert os.path.samefile(out / "shapes" / name / "geometry.npz", owner / "shapes" / name / "geometry.npz")


@pytest.mark.slow
def test_shards_are_disjoint_and_cover_raw(prepared):
    names = {p.name for p in raw_shapes(prepared["raw"])}
    members = [set(Dataset.open(s).shapes) for s in prepared["shards"]]
    failed = [{f["name"] for f in json.loads((s / "report.json").read_text())["failed"]} for s in prepared["shards"]]
    assert set().union(*members, *failed) == names and sum(map(len, members)) + sum(map(len, failed)) == len(names)
    for k, (shapes, bad) in enumerate(zip(members, failed)):
        assert all(shard_of(name, 4) == k for name in shapes | bad)


def test_shard_membership_is_a_stable_hash_of_the_name(tmp_path):
    # pinned (a change would reshuffle every existing shard), and a shape keeps its shard when RAW grows
    assert [shard_of(n, 4) for n in ("table_00000", "table_00003", "table_00006")] == [1, 3, 0]
    assert shard_of("chair_01234", 16) == 2
    raw = tmp_path / "raw"
    for name in [f"s{i}" for i in range(200)]:
        (raw / name).mkdir(parents=True)
    before = {k: {p.name for p in raw_shapes(raw, (k, 4))} for k in range(4)}
    for name in [f"t{i}" for i in range(200)]:
        (raw / name).mkdir()
    after = {k: {p.name for p in raw_shapes(raw, (k, 4))} for k in range(4)}
    assert all(before[k] <= after[k] for k in range(4)) and sum(map(len, after.values())) == 400
    assert all(60 <= len(after[k]) <= 140 for k in range(4))  # roughly even


@pytest.mark.parametrize("value", ["4/4", "-1/3", "a/b", "0/0", "3", "1/2/3", "", " /4", "1.0/4"])
def test_a_bad_shard_is_a_one_line_error(tmp_path, value):
    raw, out = tmp_path / "raw", tmp_path / "ds"
    (raw / "table_00000").mkdir(parents=True)
    rc, lines = run_cli("data", "prepare", raw, "--out", out, f"--shard={value}", *FLAGS)
    assert rc == 2 and len(lines) == 1 and "--shard" in lines[0] and "0 <= K < N" in lines[0], lines
    assert not out.exists()  # refused before any work
    rc, lines = run_cli("data", "prepare", raw, "--out", out, "--shard", "-1/3", *FLAGS)
    assert rc == 2 and len(lines) == 1 and "--shard" in lines[0]  # argparse takes -1/3 for an option
    for bad in ((4, 4), (0, 0), (-1, 3), (1,), ("0", "4"), (True, 2)):
        with pytest.raises(TmnetError, match="0 <= K < N"):
            prepare(raw, out, FAST, shard=bad)
    assert not out.exists()


@pytest.mark.slow
def test_a_resume_must_name_the_same_shard(prepared, tmp_path):
    shard_0 = copies(prepared, tmp_path)[0]
    before = (shard_0 / "manifest.json").read_text()
    with pytest.raises(ResumeMismatchError, match=r"shard: \[0, 4\] -> \[1, 4\]"):
        prepare(prepared["raw"], shard_0, FAST, shard=(1, 4))
    rc, lines = run_cli("data", "prepare", prepared["raw"], "--out", shard_0, *FLAGS)
    assert rc == 2 and len(lines) == 1 and "shard: [0, 4] -> None" in lines[0]
    rc, lines = run_cli("data", "prepare", prepared["raw"], "--out", prepared["whole"], "--shard", "0/4", *FLAGS)
    assert rc == 2 and len(lines) == 1 and "shard: None -> [0, 4]" in lines[0]
    assert (shard_0 / "manifest.json").read_text() == before
    # the same shard resumes (nothing to do); a shard that holds no shape is a valid, empty data set
    assert prepare(prepared["raw"], shard_0, FAST, shard=(0, 4))["new"] == 0
    empty = next(k for k in range(8) if not raw_shapes(prepared["raw"], (k, 8)))
    rc, _ = run_cli("data", "prepare", prepared["raw"], "--out", tmp_path / "empty", "--shard", f"{empty}/8", *FLAGS)
    assert rc == 0 and Dataset.open(tmp_path / "empty").shapes == []


@pytest.mark.slow
def test_merge_refuses_other_settings(prepared, tmp_path):
    shards = list(prepared["shards"])
    other = PrepareConfig(
        "table",
        test_fraction=0.25,
        registration=RegistrationConfig(iterations=4),
        bake=BakeConfig(l=16, alpha_threshold=0.05),
    )
    shards[0] = tmp_path / "other_0"
    prepare(prepared["raw"], shards[0], other, shard=(0, 4))
    out = tmp_path / "merged"
    rc, lines = run_cli("data", "merge", *shards, "--out", out, "--quiet")
    assert rc == 2 and len(lines) == 1, lines
    assert f"{prepared['shards'][1] / 'manifest.json'}: written with other settings" in lines[0]
    assert "bake.alpha_threshold: 0.05 -> 0.02" in lines[0]
    assert not out.exists()


@pytest.mark.slow
def test_merge_refuses_overlaps_and_incomplete_sets(prepared, tmp_path):
    s, whole, out = prepared["shards"], prepared["whole"], tmp_path / "merged"
    cases = {
        (s[0], s[1], s[2], s[3], s[0]): f"{s[0]} and {s[0]} are both shard 0/4",
        (s[0], s[1], s[3]): "1 of 4 shards missing (K = 2)",
        (s[1],): "3 of 4 shards missing (K = 0, 2, 3)",
        (whole, *s): f"{whole}: not a shard, but {s[0]} is",
        (whole, shutil.copytree(whole, tmp_path / "again")): f"is in both {whole} and {tmp_path / 'again'}",
        (*s, whole / "shapes"): "not a prepared data set",
    }
    empty = next(k for k in range(8) if not raw_shapes(prepared["raw"], (k, 8)))
    prepare(prepared["raw"], tmp_path / "of_8", FAST, shard=(empty, 8))  # no shape: instant
    cases[(*s, tmp_path / "of_8")] = "shards of different sets"
    for inputs, message in cases.items():
        rc, lines = run_cli("data", "merge", *inputs, "--out", out)
        assert rc == 2 and len(lines) == 1 and message in lines[0], (inputs, lines)
        assert not out.exists()
    rc, lines = run_cli("data", "merge", *s, "--out", s[2])
    assert rc == 2 and "is or holds the input" in lines[0]


@pytest.mark.slow
def test_merge_refuses_damage_and_goes_through_once_the_shard_is_prepared_again(prepared, tmp_path):
    shards, out = copies(prepared, tmp_path), tmp_path / "merged"
    names = [Dataset.open(s).shapes for s in shards]
    atlas = shards[2] / "shapes" / names[2][0] / "atlas_surface.png"
    data = bytearray(atlas.read_bytes())
    data[len(data) // 2] ^= 0x10
    atlas.write_bytes(bytes(data))
    with pytest.raises(
        MergeError, match=f"{atlas} fails its checksum; run the `tmnet data prepare` of {shards[2]} again"
    ):
        merge(shards, out)
    assert not out.exists()
    shutil.rmtree(shards[3] / "shapes" / names[3][0])
    rc, lines = run_cli("data", "merge", *shards, "--out", out)
    assert rc == 2 and len(lines) == 1 and "fails its checksum (and 1 more damaged shape);" in lines[0], lines
    assert not out.exists()
    for k in (2, 3):  # a resume redoes the damaged shape and prepares the missing one
        assert prepare(prepared["raw"], shards[k], FAST, shard=(k, 4))["new"] == 1
    merge(shards, out)
    assert manifest(out) == manifest(prepared["whole"])
    for name in (names[2][0], names[3][0]):
        mine, theirs = digests(out / "shapes" / name), digests(prepared["whole"] / "shapes" / name)
        assert mine.pop("summary.json") and theirs.pop("summary.json") and mine == theirs


@pytest.mark.slow
def test_merge_into_an_existing_folder_and_across_file_systems(prepared, tmp_path):
    shards, out = prepared["shards"], tmp_path / "merged"
    rc, _ = run_cli("data", "merge", *shards, "--out", out, "--quiet")
    assert rc == 0 and manifest(out) == manifest(prepared["whole"])
    rc, lines = run_cli("data", "merge", *shards, "--out", out)
    assert rc == 2 and len(lines) == 1 and "holds a data set already; --force replaces it" in lines[0]
    (out / "shapes" / "stale").mkdir()
    rc, _ = run_cli("data", "merge", *shards, "--out", out, "--force", "--quiet")
    assert rc == 0 and not (out / "shapes" / "stale").exists() and manifest(out) == manifest(prepared["whole"])
    other = tmp_path / "not_a_dataset"
    (other / "notes").mkdir(parents=True)
    rc, lines = run_cli("data", "merge", *shards, "--out", other, "--force")
    assert rc == 2 and "not empty and not a data set" in lines[0] and (other / "notes").is_dir()
    # another file system (tmpfs) cannot hold hard links to the shards: the files are copied
    shm = Path("/dev/shm")
    if not shm.is_dir() or os.stat(shm).st_dev == os.stat(tmp_path).st_dev:
        pytest.skip("no second file system to copy to")
    with tempfile.TemporaryDirectory(dir=shm) as far:
        result = merge(shards, Path(far) / "merged")
        assert result["linked"] == 0 and result["copied"] > 0
        assert manifest(Path(far) / "merged") == manifest(prepared["whole"])
