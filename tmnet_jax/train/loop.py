"""The training loop every stage shares.

`run_stage` trains one stage of a run under RUN/<stage>/: it writes the
resolved config (config.json), resumes from the newest checkpoint when there is
one (parameters, optimizer and EMA state, RNG and loader position: a resumed run
continues exactly like an uninterrupted one), logs metrics (metrics.jsonl and
TensorBoard), shows a progress bar with loss, throughput and ETA, checkpoints
every `checkpoint_every` steps and at the end, and stops with `TrainingDiverged`
at the first non-finite loss or gradient, leaving the last good checkpoint.
A stage whose last checkpoint is at its final step is not trained again.

With `eval_every` the stage's held-out loss (`StageTraining.held_out_loss` on the test
split's examples, in fixed batches) is logged as held_out_loss; the stage then
ends with the parameters of its best evaluation, saved as the checkpoint of its
final step, and with `patience` it stops after that many evaluations without a
better one (early stopping). A resumed stage starts tracking the best anew.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx

from tmnet_jax.data.loaders import Loader, LoaderConfig, Source, to_global
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.models.pure import abstract_like
from tmnet_jax.progress import Progress
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import ConfigError, OptimizerConfig, RunConfig, StageConfig
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.metrics import MetricsWriter, read_metrics
from tmnet_jax.runs.processes import compile_for_collectives, wait_for_processes
from tmnet_jax.train.mesh import batch_sharding, check_batch_size, data_mesh, replicated
from tmnet_jax.train.optim import learning_rate_schedule, make_optimizer
from tmnet_jax.train.state import TrainState, create_train_state

StepFn = Callable[[TrainState, dict[str, jax.Array]], tuple[TrainState, dict[str, jax.Array]]]
# graphdef -> (params, extra, batch) -> the mean held-out loss of the batch (a scalar; no randomness)
HeldOutLoss = Callable[[nnx.GraphDef], Callable[[Any, Any, dict[str, jax.Array]], jax.Array]]


class TrainingDiverged(TmnetError):
    """A non-finite loss or gradient: training stopped, the last good checkpoint is kept."""


@dataclass(frozen=True)
class StageTraining:
    """What a model contributes to the shared loop.

    name: the stage folder (texture_vae, part_vae, ...). train / optimizer: its configs.
    init_model: nnx.Rngs -> a freshly initialised module.
    make_step: (graphdef, optax transformation, mesh) -> a compiled step
        (TrainState, global batch) -> (TrainState, metrics with "loss" and "grad_norm").
    examples_per_item: throughput unit per source example (6 patches per part).
    unit: the throughput unit's name.
    held_out_loss: the loss early stopping watches (`HeldOutLoss`), None when the stage has none.
    compiler_options: XLA options for its held-out loss (its step's are make_step's own).
    """

    name: str
    train: StageConfig
    optimizer: OptimizerConfig
    init_model: Callable[[nnx.Rngs], nnx.Module]
    make_step: Callable[[nnx.GraphDef, optax.GradientTransformation, Any], StepFn]
    examples_per_item: int = 1
    unit: str = "examples"
    held_out_loss: HeldOutLoss | None = None
    compiler_options: dict[str, str] = field(default_factory=dict)


def held_out_batches(source: Source, batch_size: int) -> list[tuple[dict[str, np.ndarray], int]]:
    """[(batch, examples in it)] of every example of `source` in order, batch_size at a time (the last batch
    smaller)."""
    out = []
    for start in range(0, len(source), batch_size):
        items = [source[i] for i in range(start, min(start + batch_size, len(source)))]
        out.append(({k: np.stack([x[k] for x in items]) for k in items[0]}, len(items)))
    return out


class _HeldOut:
    """The held-out evaluation of a stage: the mean loss over the test examples, and the best state so far."""

    def __init__(self, stage: StageTraining, graphdef, source: Source, batch_size: int, mesh):
        self.batches = [(jax.device_put(b, replicated(mesh)), n) for b, n in held_out_batches(source, batch_size)]
        self.loss_fn = jax.jit(stage.held_out_loss(graphdef), compiler_options=stage.compiler_options or None)
        self.best_loss, self.best_step, self.best_state, self.waited = math.inf, None, None, 0

    def evaluate(self, state: TrainState, step: int) -> tuple[float, bool]:
        """(held-out loss, whether it is the best so far) at `step`; a copy of the best state is kept (the
        training step donates its input)."""
        total = sum(float(self.loss_fn(state.params, state.extra, batch)) * n for batch, n in self.batches)
        loss = total / sum(n for _, n in self.batches)
        better = loss < self.best_loss
        if better:
            self.best_loss, self.best_step, self.best_state, self.waited = loss, step, jax.tree.map(jnp.copy, state), 0
        else:
            self.waited += 1
        return loss, better


def run_stage(
    stage: StageTraining,
    config: RunConfig,
    source: Source,
    workdir: str | Path,
    *,
    mesh=None,
    progress: bool = True,
    held_out: Source | None = None,
) -> dict[str, Any]:
    """Train `stage` on `source` (a map-style source of examples) under workdir/<stage.name>/; `held_out` (the
    test split's examples) is evaluated when the stage's `eval_every` asks for it.

    Returns {"stage", "steps", "resumed_from", "trained_steps", "seconds", "final": last logged metrics,
    "checkpoint": newest checkpoint step, "best": {"step", "held_out_loss"} or None, "stopped_early"}. Raises
    TrainingDiverged on a non-finite loss.
    """
    layout = RunLayout(workdir)
    stage_dir = layout.stage_dir(stage.name)
    if layout.import_path(stage.name).exists():
        raise ConfigError(
            f"{stage_dir}: imported from a reference checkpoint ({layout.import_path(stage.name).name}), which holds "
            "no training state; train into another --workdir"
        )
    if layout.export_path.exists():
        raise ConfigError(
            f"{layout.root}: an exported run ({layout.export_path.name}: model items only, no training state); "
            "train into another --workdir"
        )
    mesh = mesh if mesh is not None else data_mesh()
    cfg = stage.train
    check_batch_size(cfg.batch_size, mesh, f"{stage.name}: batch_size")
    lead = jax.process_index() == 0
    tx = make_optimizer(stage.optimizer, cfg.steps)
    schedule = learning_rate_schedule(stage.optimizer, cfg.steps)
    graphdef, fresh = create_train_state(stage.init_model(nnx.Rngs(cfg.seed)), tx, cfg.seed)
    if lead:  # only once the model builds: a config it rejects must not be recorded as the stage's
        stage_dir.mkdir(parents=True, exist_ok=True)
        layout.write_stage_config(stage.name, config)
    wait_for_processes(f"{stage.name}: model built")  # device_put below compares the state across processes
    state = jax.device_put(fresh, replicated(mesh))
    checkpoints = Checkpoints(layout.checkpoints_dir(stage.name), keep=cfg.keep_checkpoints)
    loader = Loader(source, LoaderConfig(batch_size=cfg.batch_size, seed=cfg.seed))
    start = 0
    if checkpoints.latest_step() is not None:
        target = abstract_like(fresh, replicated(mesh))
        try:
            model, train, loader_state, start = checkpoints.restore(target.model_item(), target.train_item())
        except BaseException:  # every checkpoint damaged: release orbax's threads before the error goes up
            checkpoints.close()
            raise
        state = TrainState.from_items(model, train)
        loader.restore(loader_state)
    summary = {
        "stage": stage.name,
        "steps": cfg.steps,
        "resumed_from": start,
        "trained_steps": 0,
        "seconds": 0.0,
        "final": {},
        "checkpoint": checkpoints.latest_step(),
        "best": None,
        "stopped_early": False,
    }
    if start >= cfg.steps:
        checkpoints.close()
        summary["final"] = _last_logged(layout.metrics_path(stage.name))
        return summary

    step_fn = stage.make_step(graphdef, tx, mesh)
    sharding = batch_sharding(mesh)
    writer = MetricsWriter(stage_dir, resume_step=start) if lead else None
    bar = Progress(cfg.steps, label=stage.name, enabled=progress and lead, initial=start)
    window: list[dict[str, float]] = []
    step, t0, window_t0 = start, time.perf_counter(), time.perf_counter()
    per_step = cfg.batch_size * stage.examples_per_item
    evaluation = None
    if cfg.eval_every and held_out is not None and len(held_out) and stage.held_out_loss is not None:
        evaluation = _HeldOut(stage, graphdef, held_out, cfg.batch_size, mesh)
    try:
        while step < cfg.steps:
            batch = to_global(next(loader), sharding)
            if step == start:
                compile_for_collectives(step_fn, state, batch, name=f"{stage.name}: step compiled")
            state, metrics = step_fn(state, batch)
            metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
            if not (math.isfinite(metrics["loss"]) and math.isfinite(metrics.get("grad_norm", 0.0))):
                checkpoints.wait()
                last = checkpoints.latest_step()
                raise TrainingDiverged(
                    f"{stage.name}: non-finite loss ({metrics['loss']}) or gradient at step {step + 1}; training "
                    "stopped. "
                    + (
                        f"The last good checkpoint (step {last}) in {checkpoints.directory} is kept."
                        if last is not None
                        else "No checkpoint had been written yet."
                    )
                )
            step += 1
            window.append(metrics)
            if step % cfg.log_every == 0 or step == cfg.steps:
                now = time.perf_counter()
                logged = {k: float(np.mean([m[k] for m in window])) for k in window[0]}
                logged["learning_rate"] = float(schedule(step - 1))
                logged[f"{stage.unit}_per_second"] = len(window) * per_step / max(now - window_t0, 1e-9)
                window, window_t0 = [], now
                if evaluation is not None and (step % cfg.eval_every == 0 or step == cfg.steps):
                    logged["held_out_loss"], _ = evaluation.evaluate(state, step)
                if writer is not None:
                    writer.write(step, logged)
                summary["final"] = logged
            stop = evaluation is not None and cfg.patience and evaluation.waited >= cfg.patience
            if evaluation is not None and (step == cfg.steps or stop):
                break  # the best state is saved as the final checkpoint below
            if step % cfg.checkpoint_every == 0 or step == cfg.steps:
                checkpoints.save(state.model_item(), state.train_item(), loader.state(), step)
            bar.update(1, loss=f"{metrics['loss']:.4f}", **{f"{stage.unit}/s": f"{per_step * bar.rate:.1f}"})
        if evaluation is not None:
            best = evaluation.best_state if evaluation.best_state is not None else state
            checkpoints.save(best.model_item(), best.train_item(), loader.state(), cfg.steps)
            summary["best"] = {"step": evaluation.best_step, "held_out_loss": evaluation.best_loss}
            summary["stopped_early"] = step < cfg.steps
    except KeyboardInterrupt:
        if step > start and step != checkpoints.latest_step():
            checkpoints.save(state.model_item(), state.train_item(), loader.state(), step)
        checkpoints.wait()
        raise TmnetError(
            f"{stage.name}: interrupted at step {step}; checkpoint saved, run the same command to resume"
        ) from None
    finally:
        checkpoints.wait()
        checkpoints.close()
        bar.close()
        if writer is not None:
            writer.close()
    summary.update(
        trained_steps=step - start,
        seconds=time.perf_counter() - t0,
        checkpoint=cfg.steps if summary["best"] is not None else step,
    )
    if summary["best"] is not None and jax.process_index() == 0:
        atomic_write_json(stage_dir / "best.json", summary["best"] | {"stopped_at": step, "steps": cfg.steps})
    return summary


def _last_logged(metrics_path: Path) -> dict[str, float]:
    records = read_metrics(metrics_path)
    return {k: v for k, v in records[-1].items() if k != "step"} if records else {}
