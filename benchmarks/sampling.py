"""PixelSNAIL sampling speed: the cached sampler against the naive (reference) one; prints JSON.

    python benchmarks/sampling.py [--presets tiny tmnet-top ...] [--batches 1 8] [--full] [--repeats 2]

    # the sampler's targets (docs/models.md#cached-sampler): rosinality's top prior at full size
    python benchmarks/sampling.py --presets rosinality-top --batches 1 64 --full --repeats 1

    # the priors of a run, on their real (trained or imported: tmnet import-checkpoint) weights
    python benchmarks/sampling.py --weights RUN [--stages pixelsnail_top_seed ...] --batches 1 8

For each preset and batch size: the cached sampler's wall time for whole samples
(`tmnet_jax.sampling.sample(method="cached")`, after a compile-and-warm-up call; the
median of --repeats calls) and its tokens (positions x batch) per second,
and the naive sampler's cost. The naive sampler runs the full network once per
position, so its time is measured as the median of full forward passes times the
number of positions (running it whole at realistic sizes takes hours on a CPU);
at the tiny size it is also run whole. Also reported: parameter bytes (float32),
the weight-read floor per step at batch 1. Not a test: it reports, never asserts.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
from flax import nnx

from tmnet_jax.models.pixelsnail import from_preset, param_count
from tmnet_jax.sampling import sample

# Narrower variants keep realistic grids (what the sampler's loop length depends on)
# while fitting a CPU's time; the full sizes are for GPUs (--full).
CPU_OVERRIDES = {
    "tmnet-top": dict(channel=64, res_channel=64, n_block=2, n_res_block=2, n_head=4),
    "tmnet-bottom": dict(channel=64, res_channel=64, n_block=2, n_res_block=2, cond_res_channel=64),
    "rosinality-top": dict(channel=64, res_channel=64, n_block=2, n_res_block=2, n_head=4),
    "rosinality-bottom": dict(channel=64, res_channel=64, n_block=2, n_res_block=2, cond_res_channel=64),
}


def _cond(model, batch: int):
    c = model.config
    if c.cond_is_vector:
        return jax.random.normal(jax.random.key(1), (batch, c.cond_dim))
    if c.cond_kind == "top_map":
        return jax.random.randint(jax.random.key(1), (batch, c.top_height, c.top_width), 0, c.n_codes)
    return None


@partial(jax.jit, static_argnums=0)
def _forward(graphdef, state, codes, cond):
    return nnx.merge(graphdef, state)(codes, cond, deterministic=True)


def _timed(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return times


def measure(preset: str, batch: int, full: bool, repeats: int) -> dict:
    overrides = {} if full or preset == "tiny" else CPU_OVERRIDES.get(preset, {})
    result = measure_model(from_preset(preset, **overrides), batch, repeats, naive_whole=preset == "tiny")
    return {"preset": preset, "overrides": overrides} | result


def measure_model(model, batch: int, repeats: int, naive_whole: bool = False) -> dict:
    """The cached and naive samplers' speeds on one model (see the module docstring)."""
    c = model.config
    n = c.height * c.width
    cond = _cond(model, batch)
    key = jax.random.key(0)
    t0 = time.perf_counter()
    jax.block_until_ready(sample(model, cond, key, method="cached", batch=batch))
    cached_first = time.perf_counter() - t0
    cached = statistics.median(_timed(lambda: sample(model, cond, key, method="cached", batch=batch), repeats))
    graphdef, state = nnx.split(model)
    codes = jnp.zeros((batch, c.height, c.width), jnp.int32)
    jax.block_until_ready(_forward(graphdef, state, codes, cond))
    forward = statistics.median(_timed(lambda: _forward(graphdef, state, codes, cond), max(repeats, 3)))
    result = {
        "grid": [c.height, c.width],
        "positions": n,
        "batch": batch,
        "parameters": param_count(model),
        "parameter_bytes_f32": 4 * param_count(model),
        "cached_sample_seconds": cached,
        "cached_first_call_seconds_incl_compile": cached_first,
        "cached_seconds_per_position": cached / n,
        "cached_tokens_per_second": batch * n / cached,
        "forward_pass_seconds": forward,
        "naive_sample_seconds_estimated": forward * n,
        "speedup_estimated": forward * n / cached,
        "naive_tokens_per_second_estimated": batch * n / (forward * n),
    }
    if naive_whole:
        jax.block_until_ready(sample(model, cond, key, method="naive", batch=batch))
        naive = statistics.median(_timed(lambda: sample(model, cond, key, method="naive", batch=batch), repeats))
        result.update(naive_sample_seconds_measured=naive, speedup_measured=naive / cached)
    return result


def run_priors(workdir: str, stages: list[str] | None):
    """(stage, PixelSNAIL) of a run's prior stages (RUN/pixelsnail_<level>_<part>), loaded as generation does."""
    from pathlib import Path

    from tmnet_jax.runs.restore import load_prior

    names = stages or sorted(p.name for p in Path(workdir).glob("pixelsnail_*") if (p / "config.json").exists())
    if not names:
        raise SystemExit(f"{workdir}: no pixelsnail_* stages")
    for name in names:
        level, part = name[len("pixelsnail_") :].split("_", 1)
        yield name, load_prior(workdir, level, part)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["tiny", "tmnet-top", "tmnet-bottom"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument(
        "--full", action="store_true", help="the presets' full widths (default on CPU: narrower, same grids)"
    )
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--weights", help="a run folder: time its priors on their weights instead of presets")
    parser.add_argument("--stages", nargs="+", help="with --weights: these pixelsnail_* stages (default: all)")
    args = parser.parse_args()
    full = args.full or jax.default_backend() != "cpu"
    if args.weights:
        results = [
            {"run": args.weights, "stage": stage} | measure_model(model, b, args.repeats)
            for stage, model in run_priors(args.weights, args.stages)
            for b in args.batches
        ]
    else:
        results = [measure(p, b, full, args.repeats) for p in args.presets for b in args.batches]
    json.dump(
        {
            "benchmark": "sampling",
            "machine": platform.node(),
            "jax": jax.__version__,
            "backend": jax.default_backend(),
            "device_kind": jax.devices()[0].device_kind,
            "results": results,
        },
        sys.stdout,
        indent=2,
    )
    print()


if __name__ == "__main__":
    main()
