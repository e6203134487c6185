"""`prepare` throughput on procedural chairs; prints JSON.

    python benchmarks/prepare.py [--num 50] [--workers 2] [--out runs/bench_prepare]

Synthesizes NUM chairs (seed 0), prepares them with WORKERS processes at the
default settings (l = 256, 40 registration iterations) and reports wall time
and seconds per shape per core (wall x workers / shapes). Target on the
2-core reference machine: <= 10 s per shape per core.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import time
from pathlib import Path

from tmnet_jax.data.prepare import PrepareConfig, prepare
from tmnet_jax.data.procedural.synth import synthesize


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num", type=int, default=50)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_prepare"))
    args = parser.parse_args()
    raw, dataset = args.out / "raw", args.out / "dataset"
    shutil.rmtree(dataset, ignore_errors=True)
    t0 = time.perf_counter()
    synthesize("chair", args.num, 0, raw)
    synth_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = prepare(raw, dataset, PrepareConfig("chair"), workers=args.workers)
    wall = time.perf_counter() - t0
    summaries = [json.loads(p.read_text()) for p in (dataset / "shapes").glob("*/summary.json")]
    parts = sum(len(s["parts"]) for s in summaries)
    stage = {
        k: round(sum(s["seconds"][k] for s in summaries) / max(parts, 1), 3)
        for k in ("registration", "features", "bake")
    }
    per_core = wall * args.workers / max(result["done"], 1)
    print(
        json.dumps(
            {
                "benchmark": "prepare",
                "shapes": result["done"],
                "failed": len(result["failed"]),
                "workers": args.workers,
                "cpus": os.cpu_count(),
                "synth_seconds": round(synth_s, 2),
                "wall_seconds": round(wall, 2),
                "seconds_per_shape_per_core": round(per_core, 2),
                "target_seconds_per_shape_per_core": 10.0,
                "within_target": per_core <= 10.0,
                "parts_per_shape": round(parts / max(len(summaries), 1), 2),
                "seconds_per_part_in_worker": stage,
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
