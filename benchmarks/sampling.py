"""PixelSNAIL sampling speed against the machine's floor and the reference algorithm; writes JSON records.

    python benchmarks/sampling.py [--presets rosinality-top] [--batches 1 64] [--methods cached reference]
        [--dtype float32] [--narrow] [--repeats 2] [--json FILE]

    # the issue's acceptance run: rosinality's top prior at full size, batch 1 and 64
    python benchmarks/sampling.py --presets rosinality-top --batches 1 64 --json sampling.json

    # the priors of a run, on their real (trained or imported: tmnet import-checkpoint) weights
    python benchmarks/sampling.py --weights RUN [--stages pixelsnail_top_seed ...] --batches 1 8

One record per (preset, batch, method), random weights at the preset's real sizes (--narrow: channel 64,
2 x 2 blocks, same grid, for a quick look on a CPU):

- "cached": `tmnet_jax.sampling.prior.sample` (the cached sampler) on whole maps, the median of --repeats
  calls after a first call, whose extra time is `compile_s`;
- "reference": the reference's algorithm (rosinality's `sample.py`, which TM-NET uses) on this network: at
  every position the network runs on the rows generated so far (`PixelSNAIL.first_rows_logits`), so a
  position of row i costs one forward pass over i + 1 rows. It is timed per prefix height (--reference-heights
  of them, evenly spaced, after a compile each) and summed over the H W positions with a least-squares line in
  the height for the heights not timed (`extrapolated`: true); a map of at most 64 positions runs the whole
  loop instead;
- "naive": this package's reference-behaviour sampler (`method="naive"`, the whole map at every position),
  H W times the median whole-map forward pass (run whole for maps of at most 64 positions).

Each record: preset, batch, method, tokens_per_s, seconds (one batch of maps), compile_s, params,
forward_flops (XLA's count for one map's forward pass), floor_tokens_per_s, fraction_of_floor (tokens_per_s /
floor), device, dtype, extrapolated, and `speedup` (cached over reference, on the cached record).

The floor, measured in the same run: the f32 (or --dtype) matmul rate of a 2048^3 product through jax.numpy
(`peak_flops`) and the rate of reading a 64 MiB matrix in a vector-matrix product (`bandwidth`), the better
of a measurement before and one after the records. A token cannot take less than forward_flops / (H W)
flops at the peak rate, nor less than reading the weights one step touches (the per-position ones each step,
the rows-above ones once per row, `step_bytes` + `row_bytes` / W) shared by the batch at the bandwidth:
floor seconds per token = max(flops per token / peak_flops, (step_bytes + row_bytes / W) / (batch x
bandwidth)). Not a test: it reports, never asserts.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.fileio import atomic_write_json, dumps_json
from tmnet_jax.models.pixelsnail import PRESETS, PixelSNAIL, from_preset, param_count
from tmnet_jax.sampling import cached
from tmnet_jax.sampling.prior import sample

NARROW = dict(channel=64, res_channel=64, n_block=2, n_res_block=2)
WHOLE_LOOP_POSITIONS = 64
METHODS = ("cached", "reference", "naive")


def narrow_overrides(preset: str) -> dict:
    """Narrower layers on the preset's real grid (what the loop length depends on)."""
    if preset == "tiny":
        return {}
    config = PRESETS[preset]
    heads = dict(n_head=4) if config.attention else {}
    return NARROW | heads | (dict(cond_res_channel=64) if config.cond_res_channel else {})


def random_cond(model: PixelSNAIL, batch: int):
    """A random condition of the model's kind for `batch` maps (None when unconditioned)."""
    c = model.config
    if c.cond_is_vector:
        return jax.random.normal(jax.random.key(1), (batch, c.cond_dim))
    if c.cond_kind == "top_map":
        return jax.random.randint(jax.random.key(1), (batch, c.top_height, c.top_width), 0, c.n_codes)
    return None


def timed(fn, repeats: int) -> float:
    """Median wall seconds of `repeats` calls of fn (its result waited for)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def first_call(fn) -> float:
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    return time.perf_counter() - t0


@partial(jax.jit, static_argnums=0)
def _rows_forward(graphdef, state, codes, cond):
    return nnx.merge(graphdef, state).first_rows_logits(codes, cond)


def machine_floor(dtype: str) -> dict:
    """The matmul rate (flop/s) and the weight-reading rate (bytes/s) of this machine through jax.numpy."""
    a = jnp.ones((2048, 2048), dtype)
    matmul = jax.jit(lambda a: a @ a)
    first_call(lambda: matmul(a))
    peak = 2 * 2048**3 / min(timed(lambda: matmul(a), 1) for _ in range(5))
    w = jnp.ones((8192, 2048), jnp.float32)  # 64 MiB, beyond any cache
    x = jnp.ones((1, 8192), jnp.float32)
    gemv = jax.jit(lambda x, w: x @ w)
    first_call(lambda: gemv(x, w))
    bandwidth = w.size * 4 / min(timed(lambda: gemv(x, w), 1) for _ in range(10))
    return {"peak_flops": peak, "bandwidth": bandwidth}


def weight_bytes(model: PixelSNAIL) -> tuple[int, int]:
    """(step_bytes, row_bytes): the cached sampler's weights read at every step, and those read once per row
    (every causal conv's rows-above matrix and condition projection), in the compute dtype. Of the input
    layer's kernels (kh, kw, n_codes, C) a step reads one code's row per tap, kh kw C values."""
    frozen = jax.eval_shape(lambda: cached.freeze(model))
    row = step = 0
    for path, leaf in jax.tree_util.tree_leaves_with_path(frozen):
        names = {getattr(k, "key", None) for k in path}
        values = math.prod(leaf.shape)
        if "above_t" in names:  # the same matrix transposed, for small batches: one of the two is read
            continue
        if names & {"horizontal", "vertical"} and leaf.ndim == 4:
            values = leaf.shape[0] * leaf.shape[1] * leaf.shape[3]
        if names & {"above", "cond"}:  # the condition's projection is added once per row too
            row += values * jnp.dtype(leaf.dtype).itemsize
        else:
            step += values * jnp.dtype(leaf.dtype).itemsize
    return step, row


def forward_flops(model: PixelSNAIL) -> float:
    """XLA's flop count of one whole-map forward pass (batch 1)."""
    c = model.config
    graphdef, state = nnx.split(model)
    codes = jnp.zeros((1, c.height, c.width), jnp.int32)
    analysis = _rows_forward.lower(graphdef, state, codes, random_cond(model, 1)).compile().cost_analysis()
    analysis = analysis[0] if isinstance(analysis, list) else analysis
    return float(analysis["flops"])


def time_cached(model: PixelSNAIL, batch: int, repeats: int) -> dict:
    cond, key = random_cond(model, batch), jax.random.key(0)
    first = first_call(lambda: sample(model, cond, key, method="cached", batch=batch))
    seconds = timed(lambda: sample(model, cond, key, method="cached", batch=batch), repeats)
    return {"seconds": seconds, "compile_s": max(first - seconds, 0.0), "extrapolated": False}


def reference_loop(model: PixelSNAIL, batch: int, key) -> np.ndarray:
    """The reference algorithm run whole: every position draws from the network on the rows so far."""
    c = model.config
    graphdef, state = nnx.split(model)
    cond = random_cond(model, batch)
    codes = np.zeros((batch, c.height, c.width), np.int32)
    for i in range(c.height):
        for j in range(c.width):
            logits = _rows_forward(graphdef, state, jnp.asarray(codes[:, : i + 1]), cond)[:, i, j]
            codes[:, i, j] = np.asarray(jax.random.categorical(jax.random.fold_in(key, i * c.width + j), logits))
    return codes


def time_reference(model: PixelSNAIL, batch: int, repeats: int, heights: int) -> dict:
    c = model.config
    if c.height * c.width <= WHOLE_LOOP_POSITIONS:
        first = first_call(lambda: reference_loop(model, batch, jax.random.key(0)))
        seconds = timed(lambda: reference_loop(model, batch, jax.random.key(0)), repeats)
        return {"seconds": seconds, "compile_s": max(first - seconds, 0.0), "extrapolated": False}
    graphdef, state = nnx.split(model)
    cond = random_cond(model, batch)
    timed_heights = sorted({max(1, round(c.height * (k + 1) / heights)) for k in range(heights)})
    per_position, compile_s = [], 0.0
    for h in timed_heights:
        run = partial(_rows_forward, graphdef, state, jnp.zeros((batch, h, c.width), jnp.int32), cond)
        first = first_call(run)
        per_position.append(timed(run, repeats))
        compile_s += max(first - per_position[-1], 0.0)
    if len(timed_heights) == c.height:
        row_costs = per_position
    else:  # cost ~ a + b h: least squares over the timed heights
        slope, intercept = np.polyfit(timed_heights, per_position, 1) if len(timed_heights) > 1 else (0.0, 0.0)
        if len(timed_heights) == 1:
            slope = per_position[0] / timed_heights[0]
        row_costs = [max(intercept + slope * h, 0.0) for h in range(1, c.height + 1)]
    return {
        "seconds": c.width * float(sum(row_costs)),
        "compile_s": compile_s,
        "extrapolated": True,
        "timed_heights": timed_heights,
        "timed_seconds_per_position": per_position,
    }


def time_naive(model: PixelSNAIL, batch: int, repeats: int) -> dict:
    c = model.config
    n = c.height * c.width
    cond, key = random_cond(model, batch), jax.random.key(0)
    if n <= WHOLE_LOOP_POSITIONS:
        first = first_call(lambda: sample(model, cond, key, method="naive", batch=batch))
        seconds = timed(lambda: sample(model, cond, key, method="naive", batch=batch), repeats)
        return {"seconds": seconds, "compile_s": max(first - seconds, 0.0), "extrapolated": False}
    graphdef, state = nnx.split(model)
    codes = jnp.zeros((batch, c.height, c.width), jnp.int32)
    first = first_call(lambda: _rows_forward(graphdef, state, codes, cond))
    forward = timed(lambda: _rows_forward(graphdef, state, codes, cond), max(repeats, 3))
    return {"seconds": n * forward, "compile_s": max(first - forward, 0.0), "extrapolated": True}


TIMERS = {"cached": time_cached, "naive": time_naive}


def measure(model: PixelSNAIL, batch: int, methods: list[str], repeats: int, heights: int) -> list[dict]:
    """The records of one model at one batch (the module docstring); floors are filled in by `with_floor`."""
    c = model.config
    n = c.height * c.width
    common = {
        "batch": batch,
        "params": param_count(model),
        "forward_flops": forward_flops(model),
        "device": f"{jax.default_backend()}: {jax.devices()[0].device_kind} ({os.cpu_count()} CPUs)",
        "dtype": c.dtype,
        "grid": [c.height, c.width],
    }
    common["step_bytes"], common["row_bytes"] = weight_bytes(model)
    records = []
    for method in methods:
        if method == "reference":
            timing = time_reference(model, batch, repeats, heights)
        else:
            timing = TIMERS[method](model, batch, repeats)
        records.append(common | {"method": method, "tokens_per_s": batch * n / timing["seconds"]} | timing)
        print(f"  {method:9s} batch {batch:3d}: {records[-1]['tokens_per_s']:10.2f} tokens/s", file=sys.stderr)
    by_method = {r["method"]: r for r in records}
    if "cached" in by_method and "reference" in by_method:
        by_method["cached"]["speedup"] = by_method["reference"]["seconds"] / by_method["cached"]["seconds"]
    return records


def with_floor(record: dict, floor: dict) -> dict:
    """The record with floor_tokens_per_s and fraction_of_floor (the module docstring)."""
    height, width = record["grid"]
    flops_per_token = record["forward_flops"] / (height * width)
    bytes_per_token = (record["step_bytes"] + record["row_bytes"] / width) / record["batch"]
    seconds = max(flops_per_token / floor["peak_flops"], bytes_per_token / floor["bandwidth"])
    return record | {"floor_tokens_per_s": 1 / seconds, "fraction_of_floor": record["tokens_per_s"] * seconds}


def run_priors(workdir: str, stages: list[str] | None):
    """(stage, PixelSNAIL) of a run's prior stages (RUN/pixelsnail_<level>_<part>), loaded as generation does."""
    from tmnet_jax.runs.restore import load_prior

    names = stages or sorted(p.name for p in Path(workdir).glob("pixelsnail_*") if (p / "config.json").exists())
    if not names:
        raise SystemExit(f"{workdir}: no pixelsnail_* stages")
    for name in names:
        level, part = name[len("pixelsnail_") :].split("_", 1)
        yield name, load_prior(workdir, level, part)[0]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["rosinality-top"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 64])
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=["cached", "reference"])
    parser.add_argument("--dtype", default="float32", help="compute dtype (bfloat16 for accelerators)")
    parser.add_argument("--narrow", action="store_true", help="channel 64, 2 x 2 blocks on the real grid")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--reference-heights", type=int, default=4, help="prefix heights the reference times")
    parser.add_argument("--weights", help="a run folder: time its priors on their weights instead of presets")
    parser.add_argument("--stages", nargs="+", help="with --weights: these pixelsnail_* stages (default: all)")
    parser.add_argument("--json", type=Path, help="write the JSON here (it is printed either way)")
    args = parser.parse_args()
    floor_before = machine_floor(args.dtype)
    records = []
    if args.weights:
        for stage, model in run_priors(args.weights, args.stages):
            print(f"{stage}:", file=sys.stderr)
            for batch in args.batches:
                found = measure(model, batch, args.methods, args.repeats, args.reference_heights)
                records += [{"run": args.weights, "preset": stage} | r for r in found]
    else:
        for preset in args.presets:
            overrides = (narrow_overrides(preset) if args.narrow else {}) | {"dtype": args.dtype}
            model = from_preset(preset, **overrides)
            print(f"{preset} {overrides}:", file=sys.stderr)
            for batch in args.batches:
                found = measure(model, batch, args.methods, args.repeats, args.reference_heights)
                records += [{"preset": preset, "overrides": overrides} | r for r in found]
    floor_after = machine_floor(args.dtype)
    floor = {k: max(floor_before[k], floor_after[k]) for k in floor_before}
    result = {
        "benchmark": "sampling",
        "machine": platform.node(),
        "jax": jax.__version__,
        "floor": floor | {"before": floor_before, "after": floor_after},
        "records": [with_floor(r, floor) for r in records],
    }
    if args.json:
        atomic_write_json(args.json, result)
    print(dumps_json(result))


if __name__ == "__main__":
    main()
