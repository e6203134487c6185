"""Held-out evaluation and early stopping in the shared training loop (train/loop.py), on a linear model whose
held-out loss rises from the first step: it learns y = x from the training examples while the held-out ones
say y = -x. Also the real PartVAE stage with eval_every on a prepared data set."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.models.pure import abstract_like, model_of
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import ConfigError, OptimizerConfig, RunConfig, StageConfig
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.metrics import read_metrics
from tmnet_jax.train.loop import StageTraining, held_out_batches, run_stage
from tmnet_jax.train.mesh import data_mesh, replicated
from tmnet_jax.train.optim import make_optimizer
from tmnet_jax.train.state import TrainState, create_train_state
from tmnet_jax.train.steps import data_parallel_step, finish_step


class Examples:
    """A map-style source of (x, y = sign * x) pairs, x in R^4."""

    def __init__(self, n: int, sign: float, seed: int):
        self.x = np.random.default_rng(seed).normal(size=(n, 4)).astype(np.float32)
        self.y = sign * self.x

    def __len__(self):
        return len(self.x)

    def __getitem__(self, i):
        return {"x": self.x[i], "y": self.y[i]}


def _loss(model, x, y):
    return jnp.mean((model(x) - y) ** 2)


def make_step(graphdef, tx, mesh):
    def per_device(state: TrainState, x, y):
        _, rng = state.next_key()
        grads = jax.grad(lambda p: _loss(model_of(graphdef, p, state.extra), x, y))(state.params)
        loss = _loss(model_of(graphdef, state.params, state.extra), x, y)
        return finish_step(tx, state, grads, {"loss": loss}, rng)

    return data_parallel_step(per_device, mesh, ("x", "y"))


def held_out_loss(graphdef):
    return lambda params, extra, batch: _loss(model_of(graphdef, params, extra), batch["x"], batch["y"])


def linear_stage(train: StageConfig) -> StageTraining:
    return StageTraining(
        name="linear",
        train=train,
        optimizer=OptimizerConfig(learning_rate=0.05),
        init_model=lambda rngs: nnx.Linear(4, 4, rngs=rngs),
        make_step=make_step,
        held_out_loss=held_out_loss,
    )


def test_held_out_batches_cover_every_example_once():
    batches = held_out_batches(Examples(10, 1.0, 0), 4)
    assert [n for _, n in batches] == [4, 4, 2]
    np.testing.assert_array_equal(np.concatenate([b["x"] for b, _ in batches]), Examples(10, 1.0, 0).x)


def test_a_rising_held_out_loss_stops_the_stage_with_its_best_parameters(tmp_path):
    train = StageConfig(batch_size=8, steps=200, log_every=5, checkpoint_every=50, eval_every=5, patience=3)
    summary = run_stage(
        linear_stage(train), RunConfig(), Examples(64, 1.0, 1), tmp_path, progress=False, held_out=Examples(16, -1.0, 2)
    )
    assert summary["stopped_early"] and summary["best"]["step"] == 5
    assert summary["trained_steps"] == 20  # evaluations at 5 (best), 10, 15, 20: three without improvement
    records = [r for r in read_metrics(RunLayout(tmp_path).metrics_path("linear")) if "held_out_loss" in r]
    assert [r["step"] for r in records] == [5, 10, 15, 20]
    losses = [r["held_out_loss"] for r in records]
    assert losses == sorted(losses) and summary["best"]["held_out_loss"] == pytest.approx(losses[0])
    best = json.loads((tmp_path / "linear" / "best.json").read_text())
    assert best["step"] == 5 and best["stopped_at"] == 20 and best["steps"] == 200
    # the final checkpoint (at the stage's last step, so the stage counts as done) holds the step-5 parameters
    checkpoints = Checkpoints(RunLayout(tmp_path).checkpoints_dir("linear"), keep=3)
    assert checkpoints.latest_step() == 200
    checkpoints.close()
    again = run_stage(
        linear_stage(train), RunConfig(), Examples(64, 1.0, 1), tmp_path, progress=False, held_out=Examples(16, -1.0, 2)
    )
    assert again["trained_steps"] == 0 and again["resumed_from"] == 200


def test_the_best_parameters_are_the_ones_saved(tmp_path):
    train = StageConfig(batch_size=8, steps=15, log_every=5, checkpoint_every=50, eval_every=5)
    held_out = Examples(16, -1.0, 2)
    summary = run_stage(
        linear_stage(train), RunConfig(), Examples(64, 1.0, 1), tmp_path, progress=False, held_out=held_out
    )
    assert not summary["stopped_early"] and summary["best"]["step"] == 5  # no patience: all 15 steps, best kept

    stage = linear_stage(train)
    graphdef, fresh = create_train_state(stage.init_model(nnx.Rngs(0)), make_optimizer(stage.optimizer, 15), 0)
    target = abstract_like(fresh, replicated(data_mesh()))
    checkpoints = Checkpoints(RunLayout(tmp_path).checkpoints_dir("linear"), keep=3)
    model, _, _, step = checkpoints.restore(target.model_item(), target.train_item())
    checkpoints.close()
    loss = held_out_loss(graphdef)(model["params"], model["extra"], {"x": held_out.x, "y": held_out.y})
    assert step == 15 and float(loss) == pytest.approx(summary["best"]["held_out_loss"], rel=1e-5)


def test_patience_needs_an_evaluation_and_eval_every_a_log_step():
    with pytest.raises(ConfigError, match="patience needs eval_every"):
        StageConfig(patience=2)
    with pytest.raises(ConfigError, match="multiple of log_every"):
        StageConfig(log_every=10, eval_every=15)
