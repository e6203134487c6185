"""Our cached sampler against rosinality's own sampling loop, on the same weights, same batch, one run; prints JSON.

    python benchmarks/reference_sampling.py --weights TOP.npz --torch-python /path/to/python-with-torch \\
        --rosinality /path/to/vq-vae-2-pytorch [--batches 1 8] [--rows 32] [--threads 2]

TOP.npz is a state dict of rosinality's top prior (32 x 32, 512 codes; their defaults). It is imported into a
temporary run with `tmnet import-checkpoint` (as a user would), loaded from there, and sampled whole with the
cached sampler (after a compile-and-warm-up call); then benchmarks/reference_loop.py times rosinality's
`sample_model` on the same file in the torch interpreter, on the first --rows rows (their cost grows with the
row: sampling row i re-runs the network on rows 0..i for each of its positions; 32 rows is the whole map).
Tokens per second of both and their ratio. Not a test: it reports, never asserts.

Without a state dict of real weights, make one at the right sizes from the parity fixtures' seed:

    python benchmarks/reference_sampling.py --make-weights TOP.npz
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_weights(path: Path) -> None:
    """rosinality's top prior with the seeded weights of the parity fixture preset_rosinality_top."""
    import numpy as np

    sys.path.insert(0, str(ROOT / "tests"))
    from parity_weights import reference_weights

    case = json.loads((ROOT / "tests/fixtures/parity/cases.json").read_text())["cases"]["preset_rosinality_top"]
    state = reference_weights([(k, tuple(s)) for k, s in case["keys"]], case["weights_seed"])
    np.savez(path, **state)


def ours(weights: Path, batches: list[int], repeats: int) -> list[dict]:
    import jax

    from tmnet_jax.runs.config import load_config
    from tmnet_jax.runs.imports import import_checkpoint
    from tmnet_jax.runs.restore import load_prior
    from tmnet_jax.sampling.prior import sample

    out = []
    with tempfile.TemporaryDirectory() as run:
        import_checkpoint("rosinality", "pixelsnail-top", weights, load_config("rosinality"), run)
        model = load_prior(run, "top", "seed")[0]
        n = model.config.height * model.config.width
        for batch in batches:
            key = jax.random.key(0)
            t0 = time.perf_counter()
            jax.block_until_ready(sample(model, None, key, batch=batch))
            first = time.perf_counter() - t0
            times = []
            for r in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(sample(model, None, jax.random.key(1 + r), batch=batch))
                times.append(time.perf_counter() - t0)
            seconds = statistics.median(times)
            out.append(
                {
                    "batch": batch,
                    "seconds": seconds,
                    "first_call_seconds_incl_compile": first,
                    "tokens_per_second": batch * n / seconds,
                }
            )
    return out


def reference(args, batch: int) -> dict:
    command = [
        args.torch_python,
        str(ROOT / "benchmarks" / "reference_loop.py"),
        "--rosinality",
        str(args.rosinality),
        "--weights",
        str(args.weights),
        "--batch",
        str(batch),
        "--rows",
        str(args.rows),
        "--threads",
        str(args.threads),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", type=Path, help="state dict (.npz) of rosinality's top prior")
    parser.add_argument("--make-weights", type=Path, help="write seeded weights of the right sizes there and stop")
    parser.add_argument("--torch-python", help="a Python interpreter with torch")
    parser.add_argument("--rosinality", type=Path, help="checkout of rosinality/vq-vae-2-pytorch")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--rows", type=int, default=32, help="rows the reference loop samples (32: the whole map)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    if args.make_weights:
        make_weights(args.make_weights)
        return 0
    if not (args.weights and args.torch_python and args.rosinality):
        parser.error("--weights, --torch-python and --rosinality are required")
    import jax

    results = []
    for mine in ours(args.weights, args.batches, args.repeats):
        ref = reference(args, mine["batch"])
        results.append({"batch": mine["batch"], "ours_cached": mine, "reference_loop": ref})
        results[-1]["speedup"] = mine["tokens_per_second"] / ref["tokens_per_second"]
    json.dump(
        {
            "benchmark": "reference_sampling",
            "machine": platform.node(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "weights": str(args.weights),
            "results": results,
        },
        sys.stdout,
        indent=2,
    )
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
