"""TextureVAE training throughput against the machine's floor and the PyTorch reference; prints JSON.

    python benchmarks/train_throughput.py [--configs tiny rosinality] [--steps 5] [--rounds 4]
        [--batch-per-device N] [--reference TORCH_PYTHON --rosinality DIR] [--json OUT]

For each config it builds the real data-parallel step (`tmnet_jax.train.texture_vae`) on a mesh over every local
device and times it on random patches of the config's size, after one compile-and-warm-up step. The paper configs
train with a global batch of 120 parts (720 patches of 256 px): on a CPU that is minutes per step, so
`--batch-per-device` (default: the config's batch, but 2 parts for 256-px configs on a CPU) sets the batch measured.

Each record has `step_s` (median), `items_per_s` (patches), `flops` (XLA's cost analysis of the compiled step),
`fraction_of_floor` (flops / step_s against the float32 matmul rate measured in the same run, `matmul_flops_per_s`),
`device` and `dtype`. With `--reference` (a Python that has torch) and `--rosinality` (a checkout of
rosinality/vq-vae-2-pytorch), a config whose TextureVAE is the `rosinality` preset is also timed as the reference's
own training step (`benchmarks/reference_train.py`) on the same images and the same weights (the parity fixtures'
seeded weights, converted), the two interleaved in `--rounds` rounds so that both see the same machine:
`reference_step_s`, `speedup` = reference_step_s / step_s. Not a test: it reports, never asserts.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent


def matmul_flops_per_s(n: int = 2048, repeats: int = 5) -> float:
    """The best float32 rate of an n x n matmul on the default device (flop/s): the floor's arithmetic rate."""
    a = jnp.asarray(np.random.default_rng(0).normal(size=(n, n)).astype(np.float32))
    mm = jax.jit(lambda a: a @ a)
    jax.block_until_ready(mm(a))
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(mm(a))
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


def compile_with_flops(step, *args) -> tuple[float | None, float]:
    """(XLA's flop count of `step` compiled for args, or None when the backend reports none; seconds the
    compilation took)."""
    t0 = time.perf_counter()
    analysis = step.lower(*args).compile().cost_analysis()
    seconds = time.perf_counter() - t0
    if isinstance(analysis, list):
        analysis = analysis[0] if analysis else {}
    flops = (analysis or {}).get("flops")
    return (float(flops) if flops else None), seconds


class Reference:
    """benchmarks/reference_train.py in a torch interpreter, answering `steps K` requests."""

    def __init__(self, python: str, rosinality: Path, images: np.ndarray, workdir: Path):
        batch = workdir / "batch.npz"
        np.savez(batch, images=images)
        self.weights = workdir / "weights.npz"
        cmd = [python, str(HERE / "reference_train.py"), "--rosinality", str(rosinality), "--batch", str(batch)]
        cmd += ["--weights-out", str(self.weights), "--threads", str(_cpu_threads())]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the reference ({self.proc.args[0]}) ended without an answer")
        return json.loads(line)

    def steps(self, k: int) -> list[float]:
        self.proc.stdin.write(f"steps {k}\n")
        self.proc.stdin.flush()
        return self._read()["times"]

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.stdin.write("quit\n")
            self.proc.stdin.flush()
            self.proc.wait(timeout=60)


def _cpu_threads() -> int:
    return len(os.sched_getaffinity(0))


def _is_rosinality(config) -> bool:
    from tmnet_jax.models.texture_vae import texture_vae_preset

    return config.texture_vae == texture_vae_preset("rosinality")


def measure(config_name: str, steps: int, rounds: int, batch_per_device: int | None, reference: dict | None) -> dict:
    from flax import nnx

    from tmnet_jax.models.convert.vqvae import convert_vqvae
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
    c = config.texture_vae.channels
    rng = np.random.default_rng(0)
    patches = rng.uniform(-1, 1, (batch, 6, config.l, config.l, c)).astype(np.float32)
    if c == 4:
        patches[..., -1] = np.where(patches[..., -1] > -0.6, 1.0, -1.0)
    ref = None
    if reference and _is_rosinality(config):
        tmp = Path(tempfile.mkdtemp(prefix="tmnet-reference-"))
        ref = Reference(reference["python"], reference["rosinality"], patches.reshape((-1,) + patches.shape[2:]), tmp)
        with np.load(ref.weights, allow_pickle=False) as data:
            model = convert_vqvae({k: data[k] for k in data.files}, config.texture_vae, "rosinality")
    else:
        model = stage.init_model(nnx.Rngs(0))
    tx = make_optimizer(stage.optimizer, stage.train.steps)
    graphdef, state = create_train_state(model, tx, 0)
    state = jax.device_put(state, replicated(mesh))
    step = stage.make_step(graphdef, tx, mesh)
    data = {"patches": jax.device_put(patches, batch_sharding(mesh))}
    flops, compile_s = compile_with_flops(step, state, data)
    state, metrics = step(state, data)  # warm-up
    jax.block_until_ready(metrics)
    times, ref_times = [], []
    try:
        for _ in range(rounds):
            for _ in range(steps):
                t0 = time.perf_counter()
                state, metrics = step(state, data)
                jax.block_until_ready(metrics)
                times.append(time.perf_counter() - t0)
            if ref is not None:
                ref_times += ref.steps(steps)
    finally:
        if ref is not None:
            ref.close()
    step_s = statistics.median(times)
    record = {
        "stage": "texture-vae",
        "config": config_name,
        "l": config.l,
        "devices": devices,
        "device": jax.devices()[0].device_kind,
        "dtype": str(jnp.dtype(patches.dtype)),
        "batch_parts": batch,
        "batch_patches": batch * 6,
        "config_batch_parts": config.texture_train.batch_size,
        "step_s": step_s,
        "step_s_min": min(times),
        "steps_timed": len(times),
        "compile_s": compile_s,
        "items_per_s": batch * 6 / step_s,
        "item": "patch",
        "flops": flops,
        "loss_after": float(metrics["loss"]),
    }
    if ref is not None:
        reference_step_s = statistics.median(ref_times)
        record.update(
            reference="rosinality VQVAE, train mode (EMA codebooks), MSE + 0.25 latent loss, Adam",
            reference_torch=ref.info.get("torch"),
            reference_threads=ref.info.get("threads"),
            reference_step_s=reference_step_s,
            reference_step_s_min=min(ref_times),
            speedup=reference_step_s / step_s,
        )
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--configs",
        nargs="+",
        default=["tiny", "rosinality"],
        help="packaged config names or config files (default: tiny rosinality)",
    )
    parser.add_argument("--steps", type=int, default=5, help="timed steps per round (default 5)")
    parser.add_argument("--rounds", type=int, default=4, help="rounds, each ours then the reference's (default 4)")
    parser.add_argument(
        "--batch-per-device",
        type=int,
        help="parts per device (default: the config's batch; 2 for 256-px configs on a CPU)",
    )
    parser.add_argument("--reference", metavar="TORCH_PYTHON", help="a Python with torch, for the reference step")
    parser.add_argument("--rosinality", type=Path, help="a checkout of rosinality/vq-vae-2-pytorch (with --reference)")
    parser.add_argument("--json", type=Path, help="write the JSON here (it is printed either way)")
    args = parser.parse_args()
    if bool(args.reference) != bool(args.rosinality):
        parser.error("--reference and --rosinality go together")
    reference = {"python": args.reference, "rosinality": args.rosinality} if args.reference else None
    peak_before = matmul_flops_per_s()
    results = [measure(name, args.steps, args.rounds, args.batch_per_device, reference) for name in args.configs]
    peak = max(peak_before, matmul_flops_per_s())
    for record in results:
        record["matmul_flops_per_s"] = peak
        record["fraction_of_floor"] = record["flops"] / record["step_s"] / peak if record["flops"] else None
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
