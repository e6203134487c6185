"""The benchmarks a user runs (benchmarks/sampling.py, benchmarks/generate.py), run as a user runs them on the
tiny sizes: their records have every field the docs name, and what they measure is consistent with itself."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tmnet_jax.runs.config import load_config

ROOT = Path(__file__).resolve().parents[1]
SAMPLING_FIELDS = {
    "preset",
    "batch",
    "method",
    "tokens_per_s",
    "seconds",
    "compile_s",
    "params",
    "forward_flops",
    "floor_tokens_per_s",
    "fraction_of_floor",
    "device",
    "dtype",
    "extrapolated",
}
GENERATE_FIELDS = {
    "size",
    "total_s",
    "seed_top_s",
    "seed_bottom_s",
    "others_top_s",
    "others_bottom_s",
    "decode_s",
    "write_s",
    "device",
    "dtype",
    "fraction_of_floor",
}


def run_benchmark(script: str, tmp_path: Path, *args: str) -> dict:
    out = tmp_path / f"{script}.json"
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / f"{script}.py"), *args, "--json", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    written = json.loads(out.read_text())
    assert json.loads(done.stdout) == written
    return written


@pytest.mark.slow
def test_sampling_benchmark_records(tmp_path):
    result = run_benchmark(
        "sampling", tmp_path, "--presets", "tiny", "--batches", "1", "2", "--methods", "cached", "reference", "naive"
    )
    records = result["records"]
    assert [(r["batch"], r["method"]) for r in records] == [
        (b, m) for b in (1, 2) for m in ("cached", "reference", "naive")
    ]
    for r in records:
        assert SAMPLING_FIELDS <= set(r)
        assert r["preset"] == "tiny" and r["dtype"] == "float32" and r["extrapolated"] is False  # 32 positions: whole
        assert r["tokens_per_s"] == pytest.approx(r["batch"] * 8 * 4 / r["seconds"])
        # the floor is a bound: no method may beat it
        assert 0.0 < r["fraction_of_floor"] <= 1.0
        assert r["floor_tokens_per_s"] == pytest.approx(r["tokens_per_s"] / r["fraction_of_floor"])
    for r in records:
        if r["method"] == "cached":
            assert np.isfinite(r["speedup"]) and r["speedup"] > 0  # recorded; how fast is the benchmark's to say


@pytest.mark.slow
def test_generate_benchmark_times_a_whole_chair(tmp_path):
    record = run_benchmark("generate", tmp_path, "--sizes", "tiny")["records"][0]
    assert GENERATE_FIELDS <= set(record) and record["size"] == "tiny"
    phases = [record[k] for k in GENERATE_FIELDS if k.endswith("_s") and k not in ("total_s", "write_s")]
    assert all(t > 0.0 for t in phases + [record["write_s"]])
    assert sum(phases) <= record["split_total_s"] * 1.01 and record["write_s"] < record["total_s"]
    # the seed part's 48 x 8 top and 96 x 16 bottom maps, then 4 other parts' (the mirrored 3 share)
    assert record["tokens"] == 5 * (48 * 8 + 96 * 16)
    assert 0.0 < record["fraction_of_floor"] <= 1.0


TRAIN_FIELDS = {
    "stage",
    "config",
    "step_s",
    "items_per_s",
    "item",
    "items_per_step",
    "batch",
    "parameters",
    "flops",
    "matmul_flops_per_s",
    "fraction_of_floor",
    "device",
    "dtype",
    "compile_s",
}


def test_train_throughput_records(tmp_path):
    """One record per stage, each timing the stage's real step on a batch of the config's sizes."""
    config = str(ROOT / "tests" / "micro_config.py")
    result = run_benchmark("train_throughput", tmp_path, "--configs", config, "--steps", "2", "--rounds", "2")
    records = {r["stage"]: r for r in result["results"]}
    assert list(records) == ["part-vae", "sp-vae", "texture-vae", "prior-top", "prior-bottom", "image-condition"]
    for r in records.values():
        assert TRAIN_FIELDS <= set(r), r["stage"]
        assert r["dtype"] == "float32" and r["steps_timed"] == 4 and r["batch"] == 4 and r["parameters"] > 0
        assert r["items_per_s"] == pytest.approx(r["items_per_step"] / r["step_s"])
        assert r["flops"] > 0 and np.isfinite(r["loss_after"])
        assert 0.0 < r["fraction_of_floor"] <= 1.0  # the matmul rate bounds what the step can reach
        assert r["fraction_of_floor"] == pytest.approx(r["flops"] / r["step_s"] / r["matmul_flops_per_s"])
        assert "speedup" not in r  # no reference without --reference
    assert records["texture-vae"]["items_per_step"] == 4 * 6 and records["texture-vae"]["item"] == "patch"
    assert records["part-vae"]["item"] == "part" and records["sp-vae"]["item"] == "shape"
    micro = load_config(config)
    for level in ("top", "bottom"):
        prior = getattr(micro, f"prior_{level}")
        assert records[f"prior-{level}"]["item"] == "token"
        assert records[f"prior-{level}"]["items_per_step"] == 4 * prior.height * prior.width
    top = records["prior-top"]
    # the image-guided prior is the top prior plus the image encoder
    assert records["image-condition"]["parameters"] > top["parameters"]


def test_train_throughput_cases():
    """The rosinality config is an image model: only its TextureVAE and priors are measured."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from train_throughput import STAGES, cases
    finally:
        sys.path.pop(0)
    assert cases(["tiny"], list(STAGES)) == [(s, "tiny") for s in STAGES]
    assert cases(["rosinality"], list(STAGES)) == [
        ("texture-vae", "rosinality"),
        ("prior-top", "rosinality"),
        ("prior-bottom", "rosinality"),
    ]
