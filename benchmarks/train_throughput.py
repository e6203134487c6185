"""Training throughput of every stage against the machine's floor and the PyTorch references; prints JSON.

    python benchmarks/train_throughput.py [--configs tiny chair rosinality] [--stages STAGE ...] [--steps 3]
        [--rounds 2] [--batch-per-device N] [--reference TORCH_PYTHON --rosinality DIR --tmnet DIR] [--json OUT]

Stages: part-vae, sp-vae, texture-vae, prior-top, prior-bottom and image-condition (the image-guided top prior,
whose image encoder trains through the prior's loss). For each config and stage it builds the stage's real
data-parallel step (`tmnet_jax.train`) on a mesh over every local device, and times it on random inputs of the
config's sizes after one compile-and-warm-up step. The `rosinality` config is an image model: only its
texture-vae and prior stages are measured. The paper configs train with batches that take minutes per step on a
CPU (720 patches of 256 px for the TextureVAE), so on a CPU the 256-px configs' TextureVAE and priors are measured
with 2 examples per device; `--batch-per-device` sets every stage's batch instead.

Each record has `step_s` (median), `items_per_s` (`item`: part, shape, patch or token), `flops` (XLA's cost
analysis of the compiled step), `fraction_of_floor` (flops / step_s against the float32 matmul rate measured in
the same run, `matmul_flops_per_s`), `device` and `dtype`.

With `--reference` (a Python that has torch, einops, scipy and torch_geometric), `--rosinality` (a checkout of
rosinality/vq-vae-2-pytorch) and `--tmnet` (IGLICT/TM-NET), five records also time the reference network's own
training step (`benchmarks/reference_train.py`) on the same batch and the same weights (the parity fixtures'
seeded weights, converted; our step then runs the reference's architecture): rosinality's VQ-VAE and top and
bottom PixelSNAIL under the `rosinality` config, the authors' GeoVAE and SP-VAE under `chair`. The two are
interleaved in `--rounds` rounds so that both see the same machine: `reference_step_s`, `speedup` =
reference_step_s / step_s. Not a test: it reports, never asserts.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from functools import partial
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np

HERE = Path(__file__).resolve().parent
STAGES = ("part-vae", "sp-vae", "texture-vae", "prior-top", "prior-bottom", "image-condition")
IMAGE_MODEL_STAGES = ("texture-vae", "prior-top", "prior-bottom")  # what the rosinality config describes
# (stage, config) -> the reference network (reference_train.py --kind) that the record is also timed against
REFERENCES = {
    ("texture-vae", "rosinality"): "vqvae",
    ("prior-top", "rosinality"): "pixelsnail-top",
    ("prior-bottom", "rosinality"): "pixelsnail-bottom",
    ("part-vae", "chair"): "geovae",
    ("sp-vae", "chair"): "spvae",
}
REFERENCE_DESCRIPTIONS = {
    "vqvae": "rosinality VQVAE, train mode (EMA codebooks), MSE + 0.25 latent loss, Adam",
    "pixelsnail-top": "rosinality PixelSNAIL top (train_pixelsnail.py sizes), dropout 0.1, cross-entropy, Adam",
    "pixelsnail-bottom": "rosinality PixelSNAIL bottom conditioned on the top map, dropout 0.1, cross-entropy, Adam",
    "geovae": "the authors' GeoVAE (hidden 64, chair template), MSE x 9N + 0.001 KL, Adam",
    "spvae": "the authors' SPVAE (8 parts, BatchNorm in training mode), summed squared error + 0.001 KL, Adam",
}
CPU_PAPER_BATCH = 2  # examples per device of the 256-px configs' TextureVAE and priors on a CPU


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

    def __init__(self, kind: str, reference: dict, batch: dict[str, np.ndarray], workdir: Path):
        batch_path = workdir / "batch.npz"
        np.savez(batch_path, **batch)
        self.weights = workdir / "weights.npz"
        cmd = [reference["python"], str(HERE / "reference_train.py"), "--kind", kind, "--batch", str(batch_path)]
        cmd += ["--rosinality", str(reference["rosinality"]), "--tmnet", str(reference["tmnet"])]
        cmd += ["--weights-out", str(self.weights), "--threads", str(_cpu_threads())]
        self.proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.info = self._read()

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the reference ({' '.join(self.proc.args[1:4])}) ended without an answer")
        return json.loads(line)

    def state_dict(self) -> dict[str, np.ndarray]:
        with np.load(self.weights, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}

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


@dataclasses.dataclass(frozen=True)
class Bench:
    """One stage's step at one config: our batch and the same batch in the reference's form, the model (fresh, or
    from the reference's state dict), and what the shared loop's StageTraining gives the step."""

    data: dict[str, np.ndarray]
    reference_batch: dict[str, np.ndarray]
    init_model: Callable[[dict[str, np.ndarray] | None], Any]
    stage: Any  # tmnet_jax.train.loop.StageTraining: make_step, optimizer, train
    items: int
    item: str


def _rngs():
    from flax import nnx

    return nnx.Rngs(0)


def part_vae_bench(config, batch: int, rng) -> Bench:
    from tmnet_jax.models.convert.geometry import AUTHORS_PART_VAE, convert_geovae
    from tmnet_jax.runs.restore import build_part_vae
    from tmnet_jax.train.part_vae import part_vae_training

    n = build_part_vae(config, _rngs()).num_vertices
    features = rng.uniform(-0.95, 0.95, (batch, n, 9)).astype(np.float32)

    def init(state):
        if state is None:
            return build_part_vae(config, _rngs())
        return convert_geovae(state, AUTHORS_PART_VAE, config.category)

    return Bench(
        {"features": features}, {"features": features}, init, part_vae_training(config, "bench"), batch, "part"
    )


def sp_vae_bench(config, batch: int, rng) -> Bench:
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.geometry.structure import StructureLayout
    from tmnet_jax.models.convert.geometry import AUTHORS_SP_VAE, convert_spvae
    from tmnet_jax.models.sp_vae import shape_statistics
    from tmnet_jax.runs.restore import build_sp_vae
    from tmnet_jax.train.sp_vae import sp_vae_training

    n, d = get_category(config.category).num_parts, config.part_vae.latent
    layout = StructureLayout(n).binary_mask()
    latents = rng.uniform(-1, 1, (batch, n, d)).astype(np.float32)
    structure = rng.uniform(-1, 1, (batch, n, layout.size)).astype(np.float32)
    structure[..., layout] = rng.integers(0, 2, structure[..., layout].shape)
    stats = shape_statistics(latents, structure)
    inputs = np.concatenate([latents, structure], axis=-1).reshape(batch, -1)

    def init(state):
        if state is None:
            return build_sp_vae(config, _rngs(), stats)
        return convert_spvae(state, AUTHORS_SP_VAE, num_parts=n, part_latent=d)

    data = {"latents": latents, "structure": structure}
    return Bench(data, {"inputs": inputs}, init, sp_vae_training(config, stats), batch, "shape")


def texture_vae_bench(config, batch: int, rng) -> Bench:
    from tmnet_jax.models.convert.vqvae import convert_vqvae
    from tmnet_jax.train.texture_vae import texture_vae_training

    stage = texture_vae_training(config)
    c = config.texture_vae.channels
    patches = rng.uniform(-1, 1, (batch, 6, config.l, config.l, c)).astype(np.float32)
    if c == 4:
        patches[..., -1] = np.where(patches[..., -1] > -0.6, 1.0, -1.0)

    def init(state):
        if state is None:
            return stage.init_model(_rngs())
        return convert_vqvae(state, config.texture_vae, "rosinality")

    images = patches.reshape((-1,) + patches.shape[2:])
    return Bench({"patches": patches}, {"images": images}, init, stage, batch * 6, "patch")


def prior_bench(config, batch: int, rng, level: str, image: bool = False) -> Bench:
    from tmnet_jax.models.convert.pixelsnail import convert_pixelsnail
    from tmnet_jax.runs.restore import prior_config
    from tmnet_jax.runs.sources import blank_image
    from tmnet_jax.train.pixelsnail import make_prior_step, prior_training

    if image:
        guide = dataclasses.replace(config.image_condition, enabled=True)
        top = dataclasses.replace(config.prior_top, cond_dim=config.prior_top.cond_dim + guide.image_dim)
        config = dataclasses.replace(config, image_condition=guide, prior_top=top)
    prior = prior_config(config, level)
    codes = rng.integers(0, prior.n_codes, (batch, prior.height, prior.width)).astype(np.int32)
    data = {"codes": codes}
    if prior.cond_kind == "top_map":
        data["cond"] = rng.integers(0, prior.n_codes, (batch, prior.top_height, prior.top_width)).astype(np.int32)
    elif prior.cond_kind == "vector":
        data["cond"] = rng.normal(size=(batch, prior.cond_dim - (guide.image_dim if image else 0))).astype(np.float32)
    if image:  # guide crops: RGB in [-1, 1] times a mask, then the mask
        crops = np.repeat(blank_image(guide)[None], batch, axis=0)
        mask = (rng.uniform(size=crops.shape[:3]) > 0.3).astype(np.float32)
        crops[..., :3] = rng.uniform(-1, 1, crops.shape[:3] + (3,)) * mask[..., None]
        crops[..., 3] = mask
        data["image"] = crops
    stage = dataclasses.replace(
        prior_training(config, level, "seed"), make_step=partial(make_prior_step, keys=tuple(data))
    )

    def init(state):
        if state is None:
            return stage.init_model(_rngs())
        return convert_pixelsnail(state, prior, "rosinality")

    return Bench(data, data, init, stage, codes.size, "token")


BENCHES = {
    "part-vae": part_vae_bench,
    "sp-vae": sp_vae_bench,
    "texture-vae": texture_vae_bench,
    "prior-top": partial(prior_bench, level="top"),
    "prior-bottom": partial(prior_bench, level="bottom"),
    "image-condition": partial(prior_bench, level="top", image=True),
}


def stage_batch(stage: str, config, devices: int, on_cpu: bool) -> int:
    """Examples per device: the config's batch, or CPU_PAPER_BATCH for the 256-px TextureVAE and priors on a CPU."""
    train = {
        "part-vae": config.part_vae_train,
        "sp-vae": config.sp_vae_train,
        "texture-vae": config.texture_train,
        "prior-bottom": config.prior_bottom_train,
    }.get(stage, config.prior_top_train)
    full = max(train.batch_size // devices, 1)
    heavy = stage in ("texture-vae", "prior-top", "prior-bottom", "image-condition") and config.l >= 256
    return min(full, CPU_PAPER_BATCH) if on_cpu and heavy else full


def measure(
    stage_name: str, config_name: str, steps: int, rounds: int, batch_per_device: int | None, reference: dict | None
) -> dict:
    from tmnet_jax.runs.config import load_config
    from tmnet_jax.train.mesh import batch_sharding, data_mesh, replicated
    from tmnet_jax.train.optim import make_optimizer
    from tmnet_jax.train.state import create_train_state

    config = load_config(config_name)
    mesh = data_mesh()
    devices = mesh.devices.size
    on_cpu = jax.devices()[0].platform == "cpu"
    per_device = batch_per_device or stage_batch(stage_name, config, devices, on_cpu)
    batch = per_device * devices
    bench = BENCHES[stage_name](config, batch, np.random.default_rng(0))
    kind = REFERENCES.get((stage_name, config_name)) if reference else None
    ref = (
        Reference(kind, reference, bench.reference_batch, Path(tempfile.mkdtemp(prefix="tmnet-reference-")))
        if kind
        else None
    )
    model = bench.init_model(ref.state_dict() if ref else None)
    stage = bench.stage
    tx = make_optimizer(stage.optimizer, stage.train.steps)
    graphdef, state = create_train_state(model, tx, 0)
    state = jax.device_put(state, replicated(mesh))
    step = stage.make_step(graphdef, tx, mesh)
    data = {k: jax.device_put(v, batch_sharding(mesh)) for k, v in bench.data.items()}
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
    leaves = jax.tree.leaves(state.params)
    record = {
        "stage": stage_name,
        "config": config_name,
        "l": config.l,
        "devices": devices,
        "device": jax.devices()[0].device_kind,
        "dtype": str(jnp.result_type(*leaves)),
        "parameters": int(sum(x.size for x in leaves)),
        "batch": batch,
        "config_batch": stage_batch(stage_name, config, 1, False),
        "items_per_step": bench.items,
        "item": bench.item,
        "step_s": step_s,
        "step_s_min": min(times),
        "steps_timed": len(times),
        "compile_s": compile_s,
        "items_per_s": bench.items / step_s,
        "flops": flops,
        "loss_after": float(metrics["loss"]),
    }
    if ref is not None:
        reference_step_s = statistics.median(ref_times)
        record.update(
            reference=REFERENCE_DESCRIPTIONS[kind],
            reference_parameters=ref.info.get("parameters"),
            reference_torch=ref.info.get("torch"),
            reference_threads=ref.info.get("threads"),
            reference_step_s=reference_step_s,
            reference_step_s_min=min(ref_times),
            speedup=reference_step_s / step_s,
        )
    return record


def cases(configs: list[str], stages: list[str]) -> list[tuple[str, str]]:
    """(stage, config) pairs to measure: every stage of every config, the rosinality config's image-model ones."""
    return [(s, c) for c in configs for s in stages if c != "rosinality" or s in IMAGE_MODEL_STAGES]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "--configs",
        nargs="+",
        default=["tiny", "chair", "rosinality"],
        help="packaged config names or config files (default: tiny chair rosinality)",
    )
    parser.add_argument("--stages", nargs="+", choices=STAGES, default=list(STAGES), help="default: all")
    parser.add_argument("--steps", type=int, default=3, help="timed steps per round (default 3)")
    parser.add_argument("--rounds", type=int, default=2, help="rounds, each ours then the reference's (default 2)")
    parser.add_argument(
        "--batch-per-device",
        type=int,
        help=f"examples per device of every stage (default: the config's batch; {CPU_PAPER_BATCH} for the 256-px "
        "TextureVAE and priors on a CPU)",
    )
    parser.add_argument("--reference", metavar="TORCH_PYTHON", help="a Python with torch, for the reference steps")
    parser.add_argument("--rosinality", type=Path, help="a checkout of rosinality/vq-vae-2-pytorch (with --reference)")
    parser.add_argument("--tmnet", type=Path, help="a checkout of IGLICT/TM-NET (with --reference)")
    parser.add_argument("--json", type=Path, help="write the JSON here (it is printed either way)")
    args = parser.parse_args()
    if args.reference and not (args.rosinality and args.tmnet):
        parser.error("--reference needs --rosinality and --tmnet")
    reference = (
        {"python": args.reference, "rosinality": args.rosinality, "tmnet": args.tmnet} if args.reference else None
    )
    todo = cases(args.configs, args.stages)
    if not todo:
        parser.error("no stage to measure")
    peak_before = matmul_flops_per_s()
    results = []
    for stage, config in todo:
        print(f"{stage} @ {config} ...", file=sys.stderr, flush=True)
        results.append(measure(stage, config, args.steps, args.rounds, args.batch_per_device, reference))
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
