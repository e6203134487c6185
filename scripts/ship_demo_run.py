"""Ship a trained run as the packaged demo run (tmnet_jax/shipped/<folder>/): its model items at reduced precision
(`tmnet_jax.runs.export`) and a provenance.json with the commands, data seed, commit, wall times, the export's
precision check, the chairs `tmnet demo` shows, the data statistics its light evaluation compares against, and
the run's `tmnet eval` report.

    .venv/bin/python scripts/ship_demo_run.py --run RUN --data DATASET --eval EVAL.json --log TRAINING.log \
        --command "tmnet data synth ..." --command ... [--name demo-chair] [--dtype float16]

Each TRAINING.log (--log is repeatable: a run trained in several sittings) holds `/usr/bin/time -f
"<what> %e s"` lines (synth, prepare, train; summed over the logs) and the stages' own "trained ... in S s"
lines. An existing shipped folder is replaced.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.eval.generation import data_coherence, training_patches
from tmnet_jax.eval.geometry import describe
from tmnet_jax.eval.holes import data_hole_count, most_holes
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.box import atlas_to_patches
from tmnet_jax.geometry.holes import count_distribution
from tmnet_jax.runs.export import export_run, folder_bytes
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.priors import PriorPlan
from tmnet_jax.runs.restore import load_prior
from tmnet_jax.runs.shipped import SHIPPED_RUNS
from tmnet_jax.runs.sources import prior_sources
from tmnet_jax.sampling.geometry import GeometryModel
from tmnet_jax.sampling.textures import TextureModel

ROOT = Path(__file__).resolve().parents[1]


def wall_times(logs: list[Path]) -> dict[str, float]:
    """{what: seconds} of the `<what> <seconds> s` lines of /usr/bin/time, and {"stages": {stage: seconds}} of
    the stages' "<stage>: trained steps a..b on N devices in S s" lines, in training logs."""
    out: dict = {"stages": {}}
    for log in logs:
        text = log.read_text(errors="replace").replace("\r", "\n")
        for line in text.splitlines():
            if m := re.fullmatch(r"(\w[\w-]*) (\d+(?:\.\d+)?) s", line.strip()):
                out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(2))
        for m in re.finditer(r"([\w/]+): trained steps \d+\.\.\d+ on \d+ devices in (\d+(?:\.\d+)?) s", text):
            out["stages"][m.group(1)] = float(m.group(2))
    return out


def redness(dataset: Dataset, name: str) -> float:
    """Mean CIELAB a* (red-green) of the opaque texels of a prepared shape's back and seat: the guide chair is the
    reddest held-out one, so that the gallery shows whether red carries over."""
    from skimage.color import rgb2lab

    values = []
    for part in ("back", "seat"):
        p = dataset.parts.index(part)
        if dataset.geometry(name)["exists"][p]:
            texels = atlas_to_patches(dataset.atlas(name, part)).reshape(-1, 4)
            opaque = texels[texels[:, 3] > 127, :3]
            if len(opaque):
                values.append(rgb2lab(opaque[None].astype(np.float64) / 255.0)[0, :, 1].mean())
    return float(np.mean(values)) if values else -1e9


def precision_check(source: Path, shipped: Path, dataset: Dataset) -> dict[str, float]:
    """How far the exported weights move what the run computes: the largest vertex change of 8 decoded SP-VAE
    samples, the largest texel change of the TextureVAE decoding 4 held-out chairs' index maps, and the largest
    change of a prior's held-out NLL (bits per token)."""
    ga, gb = GeometryModel.load(source), GeometryModel.load(shipped)
    z = ga.sample_latents(8, seed=0)
    vertices = max(float(np.abs(x.shape.vertices - y.shape.vertices).max()) for x, y in zip(ga.decode(z), gb.decode(z)))
    ta, tb = TextureModel.load(source), TextureModel.load(shipped)
    texels = 0.0
    for name in dataset.split("test")[:4]:
        ids = np.flatnonzero(dataset.geometry(name)["exists"])
        maps = ta.texture_vaes.index_maps(training_patches(dataset, name), ids)
        diff = np.abs(ta.texture_vaes.decode(maps, ids) - tb.texture_vaes.decode(maps, ids)).max()
        texels = max(texels, float(diff))
    nll = {}
    from tmnet_jax.eval.stages import evaluate_prior

    for level, part in ta.plan.order():
        ma, config, _ = load_prior(source, level, part)
        mb, _, _ = load_prior(shipped, level, part)
        _, train, held = prior_sources(source, dataset, level, part, config=config)
        a, b = evaluate_prior(ma, train, held), evaluate_prior(mb, train, held)
        nll[f"{level}_{part}"] = abs(a["nll_bits_per_token"] - b["nll_bits_per_token"])
    return {"decoded_vertices_max_abs": vertices, "decoded_texels_max_abs": texels, "prior_nll_bits_abs": nll}


def showcase(dataset: Dataset, seed: int, evaluate: int = 4) -> dict:
    """The held-out chairs `tmnet demo` shows: the one with the most holes in its back (textured), the reddest
    other one (the guide), the two interpolated, and `evaluate` held-out chairs for the light evaluation (those
    two and the next ones with a back)."""
    test = dataset.split("test")
    textured = most_holes(dataset, test, seed)
    others = [n for n in test if n != textured and dataset.geometry(n)["exists"][seed]]
    guide = max(others, key=lambda n: redness(dataset, n))
    rest = [n for n in others if n != guide][: max(evaluate - 2, 0)]
    return {
        "textured": textured,
        "guide": guide,
        "interpolate": [textured, guide],
        "evaluate": [textured, guide, *rest],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--data", type=Path, required=True)
    p.add_argument("--eval", type=Path, required=True, help="the run's `tmnet eval --json` report")
    p.add_argument(
        "--log", type=Path, action="append", required=True, help="a training log with /usr/bin/time lines (repeatable)"
    )
    p.add_argument("--command", action="append", required=True, help="each command that made the run, in order")
    p.add_argument("--name", default="demo-chair", choices=sorted(SHIPPED_RUNS))
    p.add_argument("--dtype", default="float16")
    p.add_argument("--commit", help="the commit the run was trained with (default: HEAD)")
    args = p.parse_args()

    t0 = time.perf_counter()
    dataset = Dataset.open(args.data)
    raw = dataset.raw_folder()
    seeds = {json.loads((raw / n / "shape.json").read_text())["seed"] for n in dataset.shapes}
    if len(seeds) != 1:
        raise SystemExit(f"{raw}: shapes of several seeds {sorted(seeds)}")
    layout = RunLayout(args.run)
    run_config = layout.read_stage_config("sp_vae")
    seed_part = PriorPlan.of(run_config).seed
    dest = ROOT / "tmnet_jax" / "shipped" / SHIPPED_RUNS[args.name]
    if dest.exists():
        shutil.rmtree(dest)
    exported = export_run(args.run, dest, args.dtype)
    commit = (
        args.commit
        or subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
    )
    config_file = ROOT / "tmnet_jax" / "configs" / f"{run_config.name}.py"
    train, test = dataset.split("train"), dataset.split("test")
    provenance = {
        "name": args.name,
        "config": run_config.name,
        "config_sha256": hashlib.sha256(config_file.read_bytes()).hexdigest() if config_file.exists() else None,
        "commit": commit,
        "created": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "commands": args.command,
        "data": {
            "category": dataset.category,
            "num": len(dataset.shapes),
            "seed": seeds.pop(),
            "l": dataset.l,
            "test_fraction": dataset.manifest["config"]["test_fraction"],
            "split_seed": dataset.manifest["config"]["split_seed"],
            "train": len(train),
            "test": len(test),
            "held_out": test,
        },
        "wall_seconds": wall_times(args.log),
        "export": exported | {"precision": precision_check(args.run, dest, dataset)},
        "showcase": showcase(dataset, seed_part),
        "data_statistics": {
            "holes_training": count_distribution(
                [c for n in train if (c := data_hole_count(dataset, n, seed_part)) is not None]
            ),
            "seed_colour_distance_held_out": describe(data_coherence(dataset, test, seed_part)),
        },
        "eval": json.loads(args.eval.read_text()),
    }
    provenance["export"]["bytes"] = folder_bytes(dest)
    atomic_write_json(dest / "provenance.json", provenance)
    print(
        f"{dest}: {folder_bytes(dest) / 1e6:.1f} MB ({len(exported['stages'])} stages, {args.dtype}); precision "
        f"{json.dumps(provenance['export']['precision'])}; showcase {provenance['showcase']} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
