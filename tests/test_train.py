"""The shared training stack on the TextureVAE stage: device-count parity, exact resume
after kill -9, restore onto another device count and for inference, NaN stop, layout."""

from __future__ import annotations

import json
import os
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from micro_config import PATH as MICRO_CONFIG
from micro_config import micro, set_flags

from tmnet_jax.data.loaders import TexturePatchSource
from tmnet_jax.eval.stages import evaluate_texture_vae
from tmnet_jax.models.texture_vae import reconstruct
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import ConfigError, OptimizerConfig, RunConfig, override, to_dict
from tmnet_jax.runs.metrics import read_metrics
from tmnet_jax.runs.restore import load_texture_vae
from tmnet_jax.runs.sources import IndexMapSource
from tmnet_jax.train.encode import encode_dataset
from tmnet_jax.train.loop import TrainingDiverged, run_stage
from tmnet_jax.train.mesh import data_mesh
from tmnet_jax.train.optim import learning_rate_schedule, make_optimizer
from tmnet_jax.train.texture_vae import texture_vae_training, train_texture_vae

ROOT = Path(__file__).resolve().parents[1]


def micro_config(steps: int = 20, lr: float = 1e-4, **train) -> RunConfig:
    """The micro TextureVAE stage, `steps` long, logging every step, at learning rate `lr`."""
    fields = {"steps": steps, "log_every": 1, "checkpoint_every": 5, **train}
    return micro(*[f"texture_train.{k}={v}" for k, v in fields.items()], f"texture_optimizer.learning_rate={lr}")


def _losses(run: Path) -> np.ndarray:
    return np.array([r["loss"] for r in read_metrics(run / "texture_vae" / "metrics.jsonl")])


def test_schedule_and_clipping():
    cfg = OptimizerConfig(learning_rate=1e-2, schedule="cosine", warmup_steps=10)
    lr = learning_rate_schedule(cfg, 110)
    assert float(lr(0)) == 0.0 and float(lr(5)) == pytest.approx(5e-3)
    assert float(lr(10)) == pytest.approx(1e-2) and float(lr(110)) == pytest.approx(0.0, abs=1e-9)
    # clipping changes adam's second step when gradient magnitudes differ a lot between steps
    params = {"w": jnp.zeros(3)}
    grads = [{"w": jnp.array([300.0, 400.0, 0.0])}, {"w": jnp.array([0.3, -0.4, 0.1])}]

    def run(tx):
        state, out = tx.init(params), []
        for g in grads:
            update, state = tx.update(g, state, params)
            out.append(update["w"])
        return out[-1]

    clipped = run(make_optimizer(OptimizerConfig(learning_rate=0.1, clip_norm=0.5), 10))
    np.testing.assert_allclose(clipped, run(optax.chain(optax.clip_by_global_norm(0.5), optax.adam(0.1))), rtol=1e-6)
    assert not np.allclose(clipped, run(make_optimizer(OptimizerConfig(learning_rate=0.1), 10)), rtol=1e-3)
    with pytest.raises(ConfigError, match="schedule"):
        learning_rate_schedule(OptimizerConfig(schedule="linear"), 10)
    with pytest.raises(ConfigError, match="name"):
        make_optimizer(OptimizerConfig(name="sgd"), 10)


@pytest.mark.slow
def test_four_devices_match_one(prepared_tables, tmp_path):
    """The data-parallel step on 4 simulated devices follows the 1-device run over 20 steps: a median relative
    loss difference under 1e-5 (float summation order alone gives ~1e-7) and no step over 1e-3. (A small
    learning rate: float summation-order differences still flip a nearest-code decision now and then; with
    jax 0.10.2 one step differs by 1.4e-4 and the later ones by ~1e-5. With large steps the runs drift apart.)"""
    config = micro_config(steps=20)
    one = train_texture_vae(config, prepared_tables, tmp_path / "one", mesh=data_mesh(1), progress=False)
    four = train_texture_vae(config, prepared_tables, tmp_path / "four", mesh=data_mesh(4), progress=False)
    assert one["trained_steps"] == four["trained_steps"] == 20
    a, b = _losses(tmp_path / "one"), _losses(tmp_path / "four")
    assert len(a) == len(b) == 20
    relative = np.abs(a - b) / np.abs(a)
    assert np.median(relative) < 1e-5 and np.max(relative) < 1e-3, relative
    grad_a = [r["grad_norm"] for r in read_metrics(tmp_path / "one" / "texture_vae" / "metrics.jsonl")]
    grad_b = [r["grad_norm"] for r in read_metrics(tmp_path / "four" / "texture_vae" / "metrics.jsonl")]
    np.testing.assert_allclose(grad_a[0], grad_b[0], rtol=1e-3)  # a mean, not a sum, over devices


@pytest.mark.slow
def test_stage_layout_config_metrics_and_keep_last(prepared_tables, tmp_path):
    config = micro_config(steps=12, checkpoint_every=2, keep_checkpoints=2, log_every=3)
    summary = train_texture_vae(config, prepared_tables, tmp_path, mesh=data_mesh(2), progress=False)
    stage = tmp_path / "texture_vae"
    assert json.loads((stage / "config.json").read_text()) == to_dict(config)
    records = read_metrics(stage / "metrics.jsonl")
    assert [r["step"] for r in records] == [3, 6, 9, 12]
    assert all(
        {
            "loss",
            "l1",
            "seam",
            "commitment",
            "perplexity_top",
            "perplexity_bottom",
            "learning_rate",
            "patches_per_second",
        }
        <= set(r)
        for r in records
    )
    assert list((stage / "tensorboard").glob("events.out.tfevents.*"))
    assert Checkpoints(stage / "checkpoints").all_steps() == [10, 12]
    assert summary["checkpoint"] == 12
    again = train_texture_vae(config, prepared_tables, tmp_path, mesh=data_mesh(2), progress=False)
    assert again["trained_steps"] == 0  # finished stages are skipped
    with pytest.raises(ConfigError, match="different config"):
        train_texture_vae(override(config, ["texture_vae.n_codes=32"]), prepared_tables, tmp_path, progress=False)
    longer = train_texture_vae(
        override(config, ["texture_train.steps=14"]), prepared_tables, tmp_path, mesh=data_mesh(2), progress=False
    )
    assert longer["resumed_from"] == 12 and longer["trained_steps"] == 2
    # a config.json that lacks a field (another version wrote it) is not resumed as if it matched
    written = json.loads((stage / "config.json").read_text())
    del written["sp_vae_optimizer"]
    (stage / "config.json").write_text(json.dumps(written))
    with pytest.raises(ConfigError, match="different config .*sp_vae_optimizer"):
        train_texture_vae(override(config, ["texture_train.steps=14"]), prepared_tables, tmp_path, progress=False)
    (stage / "config.json").write_text(json.dumps(written | {"sp_vae_optimizer": to_dict(config)["sp_vae_optimizer"]}))
    with pytest.raises(ConfigError, match="prior_geometry: 'part_latent' -> 'descriptor'"):
        train_texture_vae(
            override(config, ["texture_train.steps=14", "prior_geometry=descriptor"]),
            prepared_tables,
            tmp_path,
            progress=False,
        )


@pytest.mark.slow
def test_checkpoint_from_four_devices_restores_on_one_and_for_inference(prepared_tables, tmp_path):
    config = micro_config(steps=6, checkpoint_every=3)
    train_texture_vae(config, prepared_tables, tmp_path, mesh=data_mesh(4), progress=False)
    model, restored_config, step = load_texture_vae(tmp_path)
    assert step == 6 and restored_config == config
    # inference needs no optimizer state: remove it from the checkpoint and restore again
    import shutil

    shutil.rmtree(tmp_path / "texture_vae" / "checkpoints" / "6" / "train")
    model2, _, _ = load_texture_vae(tmp_path, step=6)
    np.testing.assert_array_equal(model.quant_b.embed[...], model2.quant_b.embed[...])
    result = evaluate_texture_vae(model2, prepared_tables, "test")
    assert 0 < result["psnr"] < 100 and 0 <= result["alpha_accuracy"] <= 1 and result["parts"] > 0
    # training resumes on one device from the 4-device checkpoint at step 3
    shutil.rmtree(tmp_path / "texture_vae" / "checkpoints" / "6")
    resumed = train_texture_vae(config, prepared_tables, tmp_path, mesh=data_mesh(1), progress=False)
    assert resumed["resumed_from"] == 3 and resumed["trained_steps"] == 3


class _Poisoned:
    """A source whose example `bad` is all NaN (a corrupted file); the others are intact."""

    def __init__(self, source, bad: int | None = None, with_index: bool = False):
        self.source, self.bad, self.with_index = source, bad, with_index

    def __len__(self):
        return len(self.source)

    def __getitem__(self, index):
        example = dict(self.source[index])
        if index == self.bad:
            example["patches"] = np.full_like(example["patches"], np.nan)
        if self.with_index:
            example["index"] = np.int32(index)
        return example


def _first_new_example(source, after_step: int, batch_size: int = 4, seed: int = 0) -> tuple[int, int]:
    """(example index, step) of the first example the seeded loader shows for the first time after `after_step`."""
    from tmnet_jax.data.loaders import Loader, LoaderConfig

    loader = Loader(_Poisoned(source, with_index=True), LoaderConfig(batch_size=batch_size, seed=seed), 0, 1)
    seen: set[int] = set()
    for step in range(1, 1000):
        indices = next(loader)["index"].tolist()
        fresh = [i for i in indices if i not in seen]
        if step > after_step and fresh:
            return fresh[0], step
        seen.update(indices)
    raise AssertionError("no fresh example")


@pytest.mark.slow
def test_nan_stops_training_and_keeps_last_good_checkpoint(prepared_tables, tmp_path):
    config = micro_config(steps=30, checkpoint_every=2)
    clean = TexturePatchSource(prepared_tables, "train")
    bad_index, bad_step = _first_new_example(clean, after_step=4)
    with pytest.raises(
        TrainingDiverged, match=rf"non-finite loss .* at step {bad_step};.*last good checkpoint \(step (\d+)\)"
    ) as info:
        run_stage(
            texture_vae_training(config),
            config,
            _Poisoned(clean, bad_index),
            tmp_path,
            mesh=data_mesh(1),
            progress=False,
        )
    import re

    kept = int(re.search(r"checkpoint \(step (\d+)\)", str(info.value)).group(1))
    assert kept == (bad_step - 1) // 2 * 2  # the newest checkpoint before the bad batch
    model, _, step = load_texture_vae(tmp_path)
    assert step == kept
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in jax.tree.leaves(jax.tree.map(jnp.asarray, _state_arrays(model))))
    assert all(
        r["step"] < bad_step and np.isfinite(r["loss"])
        for r in read_metrics(tmp_path / "texture_vae" / "metrics.jsonl")
    )


def _state_arrays(model):
    from flax import nnx

    return nnx.to_pure_dict(nnx.state(model))


def _train_command(data: Path, workdir: Path, steps: int) -> list[str]:
    """`tmnet train texture-vae` of the micro config, `steps` long, logging every step and checkpointing every 4."""
    return [
        sys.executable,
        "-m",
        "tmnet_jax.cli",
        "train",
        "texture-vae",
        "--config",
        str(MICRO_CONFIG),
        "--data",
        str(data),
        "--workdir",
        str(workdir),
        "--quiet",
        "--no-eval",
        *set_flags(
            f"texture_train.steps={steps}",
            "texture_train.log_every=1",
            "texture_train.checkpoint_every=4",
            "texture_optimizer.learning_rate=1e-3",
        ),
    ]


@pytest.mark.slow
def test_kill_9_then_resume_reproduces_the_uninterrupted_losses(prepared_tables, tmp_path):
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        _train_command(prepared_tables.root, killed, 400), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    metrics = killed / "texture_vae" / "metrics.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline and len(read_metrics(metrics)) < 10 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    done = len(read_metrics(metrics))
    assert 10 <= done < 400
    # finish the run with a shorter target: same config otherwise (steps may change on resume)
    subprocess.run(_train_command(prepared_tables.root, killed, done + 6), env=env, check=True, capture_output=True)
    whole = tmp_path / "whole"
    subprocess.run(_train_command(prepared_tables.root, whole, done + 6), env=env, check=True, capture_output=True)
    a, b = _losses(killed), _losses(whole)
    assert len(a) == len(b) == done + 6
    np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_encode_writes_index_maps_for_the_priors(prepared_tables, tmp_path):
    config = micro_config(steps=2, checkpoint_every=2)
    train_texture_vae(config, prepared_tables, tmp_path, progress=False)
    index = encode_dataset(tmp_path, prepared_tables, progress=False)
    hb, ht = config.texture_vae.grid(32)
    assert index["encoded"] == len(prepared_tables.shapes) and not index["failed"]
    assert index["top_shape"] == [6 * ht, ht] and index["bottom_shape"] == [6 * hb, hb]
    source = IndexMapSource(tmp_path / "encoded")
    example = source[0]
    assert example["top"].shape == (6 * ht, ht) and example["bottom"].shape == (6 * hb, hb)
    assert 0 <= example["top"].min() and example["bottom"].max() < 16
    with np.load(tmp_path / "encoded" / f"{prepared_tables.shapes[0]}.npz") as data:
        assert data["texture_features"].shape == (len(data["parts"]), 12 * 8)
    # the maps are the model's encoding: decoding them reproduces the model's reconstruction
    model, _, _ = load_texture_vae(tmp_path)

    shape = source.items[0][0]
    part = int(example["part"])
    patches = TexturePatchSource(prepared_tables, "train" if shape in prepared_tables.split("train") else "test")
    original = next(patches[i]["patches"] for i, item in enumerate(patches.items) if item == (shape, part))
    _, (top, bottom) = reconstruct(model, original[None])
    np.testing.assert_array_equal(top.reshape(6 * ht, ht), example["top"])
    np.testing.assert_array_equal(bottom.reshape(6 * hb, hb), example["bottom"])
    again = encode_dataset(tmp_path, prepared_tables, progress=False)
    assert again["skipped"] == len(prepared_tables.shapes) and again["encoded"] == 0


LATE_PROCESS = """
import time
import numpy as np
from tmnet_jax.train.mesh import initialize_distributed
initialize_distributed()
import jax
from tmnet_jax.runs.processes import wait_for_processes
from tmnet_jax.train.mesh import data_mesh, replicated
if jax.process_index() == 1:
    time.sleep(40)
wait_for_processes("the late process")
x = jax.device_put(np.arange(4.0), replicated(data_mesh()))  # a collective: compares x across processes
print("replicated", float(x.sum()))
"""


@pytest.mark.slow
def test_processes_wait_for_a_late_one_before_a_collective():
    """Process 1 arrives 40 s late, past the 30 s in which XLA's CPU collectives connect: the barrier holds
    process 0 until it comes (without it, process 0 fails with "Gloo context initialization failed")."""
    run = subprocess.run(
        [sys.executable, str(ROOT / "launch" / "local.py"), "--processes", "2", "--cpu-devices", "1", "--"]
        + [sys.executable, "-c", LATE_PROCESS],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert run.returncode == 0, run.stdout[-3000:]
    assert "[p0] replicated 6.0" in run.stdout and "[p1] replicated 6.0" in run.stdout


@pytest.mark.slow
def test_a_process_that_fails_stops_the_run_at_once(prepared_tables, tmp_path):
    """Process 1 cannot read the data set (a host without the shared file system): its one-line error, exit
    status 2, and process 0 stopped within the launcher's grace period instead of waiting for it (JAX takes
    SIGTERM for a pre-emption notice, and its exit handler waits 5 min for the peers)."""
    command = _train_command(Path("DATA"), tmp_path / "run", 4)
    script = (
        f'if [ "$TMNET_PROCESS_ID" = 1 ]; then DATA={tmp_path / "missing"}; else DATA={prepared_tables.root}; fi; '
        + "exec "
        + " ".join('"$DATA"' if c == "DATA" else shlex.quote(c) for c in command)
    )
    t0 = time.monotonic()
    run = subprocess.run(
        [sys.executable, str(ROOT / "launch" / "local.py"), "--processes", "2", "--cpu-devices", "1", "--"]
        + ["sh", "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert run.returncode == 2, run.stdout[-3000:]
    assert f"[p1] tmnet: error: {tmp_path / 'missing' / 'manifest.json'}: missing" in run.stdout
    assert time.monotonic() - t0 < 60, run.stdout[-3000:]


@pytest.mark.slow
def test_two_processes_with_two_devices_each(prepared_tables, tmp_path):
    """launch/local.py runs 2 JAX processes x 2 CPU devices on 127.0.0.1: one 4-device data mesh."""
    bin_dir = Path(sys.executable).parent
    env = dict(os.environ, PATH=f"{bin_dir}{os.pathsep}{os.environ['PATH']}")
    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "launch" / "local.py"),
            "--processes",
            "2",
            "--cpu-devices",
            "2",
            "--",
            *_train_command(prepared_tables.root, tmp_path / "run", 8),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-3000:]
    assert "[p0] texture_vae: trained steps 0..8 on 4 devices" in run.stdout
    records = read_metrics(tmp_path / "run" / "texture_vae" / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(1, 9))  # written once, by process 0
    model, _, step = load_texture_vae(tmp_path / "run")  # restores in this single process
    assert step == 8


def test_geometry_stages_resume_under_another_texture_or_prior_config(tmp_path):
    """The PartVAEs and the SP-VAE read no TextureVAE or prior field: a run may keep them and train its texture
    stages with other settings; their own fields, and the texture stage's, still have to match."""
    from tmnet_jax.runs.config import load_config
    from tmnet_jax.runs.layout import RunLayout

    layout, config = RunLayout(tmp_path), load_config("tiny")
    for stage in ("part_vae/back", "sp_vae", "texture_vae"):
        layout.write_stage_config(stage, config)
    other = override(config, ["texture_vae.dead_fraction=0.1", "prior_top.dropout=0.2", "texture_train.batch_size=4"])
    layout.write_stage_config("part_vae/back", other)
    layout.write_stage_config("sp_vae", other)
    with pytest.raises(ConfigError, match="texture_vae.dead_fraction"):
        layout.write_stage_config("texture_vae", other)
    with pytest.raises(ConfigError, match="part_vae.latent"):
        layout.write_stage_config("part_vae/back", override(config, ["part_vae.latent=32"]))
