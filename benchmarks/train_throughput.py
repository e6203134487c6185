"""TextureVAE training throughput: patches per second per device and step time; prints JSON.

    python benchmarks/train_throughput.py [--configs tiny chair] [--steps 10] [--batch-per-device N]

For each config it builds the real data-parallel step (`tmnet_jax.train.texture_vae`) on
a mesh over every local device and times `--steps` steps (after one compile-and-warm-up
step) on random patches of the config's size. The paper configs train with a global
batch of 120 parts (720 patches of 256 px): on a CPU that is minutes per step, so
`--batch-per-device` (default: the config's batch, but 2 parts for 256-px configs on a CPU) sets the batch
measured; throughput per patch is what compares. Not a test: it reports, never asserts.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import numpy as np


def measure(config_name: str, steps: int, batch_per_device: int | None) -> dict:
    from flax import nnx

    from tmnet_jax.runs.config import load_config
    from tmnet_jax.train.mesh import batch_sharding, data_mesh, replicated
    from tmnet_jax.train.optim import make_optimizer
    from tmnet_jax.train.state import create_train_state
    from tmnet_jax.train.texture_vae import texture_stage

    config = load_config(config_name)
    stage = texture_stage(config)
    mesh = data_mesh()
    devices = mesh.devices.size
    on_cpu = jax.devices()[0].platform == "cpu"
    full = max(config.texture_train.batch_size // devices, 1)
    per_device = batch_per_device or (min(full, 2) if on_cpu and config.l >= 256 else full)
    batch = per_device * devices
    tx = make_optimizer(stage.optimizer, stage.train.steps)
    graphdef, state = create_train_state(stage.init_model(nnx.Rngs(0)), tx, 0)
    state = jax.device_put(state, replicated(mesh))
    step = stage.make_step(graphdef, tx, mesh)
    c = config.texture_vae.channels
    rng = np.random.default_rng(0)
    patches = rng.uniform(-1, 1, (batch, 6, config.l, config.l, c)).astype(np.float32)
    patches[..., -1] = np.where(patches[..., -1] > -0.6, 1.0, -1.0)
    data = {"patches": jax.device_put(patches, batch_sharding(mesh))}
    t0 = time.perf_counter()
    state, metrics = step(state, data)
    jax.block_until_ready(metrics)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        state, metrics = step(state, data)
        jax.block_until_ready(metrics)
        times.append(time.perf_counter() - t0)
    step_s = statistics.median(times)
    return {
        "config": config_name,
        "l": config.l,
        "devices": devices,
        "device_kind": jax.devices()[0].device_kind,
        "batch_parts": batch,
        "batch_patches": batch * 6,
        "config_batch_parts": config.texture_train.batch_size,
        "step_seconds_median": step_s,
        "step_seconds_min": min(times),
        "first_step_seconds_incl_compile": compile_s,
        "patches_per_second_per_device": batch * 6 / step_s / devices,
        "loss_after": float(metrics["loss"]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--configs",
        nargs="+",
        default=["tiny", "chair"],
        help="packaged config names or config files (default: tiny chair)",
    )
    parser.add_argument("--steps", type=int, default=10, help="timed steps per config (default 10)")
    parser.add_argument(
        "--batch-per-device",
        type=int,
        help="parts per device (default: the config's batch; 2 for 256-px configs on a CPU)",
    )
    parser.add_argument("--json", type=Path, help="write the JSON here (it is printed either way)")
    args = parser.parse_args()
    results = [measure(name, args.steps, args.batch_per_device) for name in args.configs]
    result = {
        "benchmark": "train_throughput",
        "machine": platform.node(),
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "results": results,
    }
    if args.json:
        from tmnet_jax.fileio import atomic_write_json

        atomic_write_json(args.json, result)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
