"""The PixelSNAIL prior stages: pixelsnail_{top,bottom}_{seed,others} under RUN/.

Each trains one conditional PixelSNAIL with cross-entropy on the index maps of
`tmnet encode` (RUN/encoded/): the top prior of the seed part conditioned on
its geometry, the top prior of the other parts conditioned on geometry and the
seed part's texture features, and the bottom priors conditioned on the part's
top map (whole atlases: a middle prior on the top map, the bottom on the middle map;
`tmnet_jax.runs.sources.PriorSource`). The step is data-parallel
(`jax.shard_map`, mean gradient, per-device dropout keys); the grid, codebook
size and condition size of the config are resolved from the encoded maps and
written to RUN/<stage>/config.json. The held-out evaluation (NLL in bits per
token against a unigram baseline) is `tmnet_jax.eval.stages.evaluate_prior`.
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import Any

import jax
import optax
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.models.conv import conv_compiler_options
from tmnet_jax.models.image_prior import prior_nll
from tmnet_jax.models.pure import model_of
from tmnet_jax.runs.config import ConfigError, RunConfig
from tmnet_jax.runs.layout import prior_stage
from tmnet_jax.runs.restore import build_prior, image_guided, prior_config, resolve_prior
from tmnet_jax.runs.sources import prior_sources
from tmnet_jax.train.loop import StageTraining, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState
from tmnet_jax.train.steps import data_parallel_step, device_mean_gradient, optimizer_update


def make_prior_step(
    graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh, keys: tuple[str, ...] = ("codes", "cond")
) -> Any:
    """The compiled data-parallel step: (TrainState, batch of `keys`) -> (TrainState, metrics); an image-guided
    prior's batch also holds "image" (its encoder trains through the same loss)."""

    def per_device(state: TrainState, *arrays):
        key, rng = state.next_key()
        dropout_key = jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))  # other masks on every device
        batch = dict(zip(keys, arrays))

        def loss_fn(params):
            model = model_of(graphdef, params, state.extra)
            return prior_nll(model, batch, deterministic=False, rngs=nnx.Rngs(dropout=dropout_key)).mean()

        loss, grads = jax.value_and_grad(loss_fn)(state.params)
        grads = device_mean_gradient(grads)
        loss = jax.lax.pmean(loss, DATA_AXIS)
        params, opt_state = optimizer_update(tx, state.params, state.opt_state, grads)
        metrics = {"loss": loss, "bits_per_token": loss / math.log(2.0), "grad_norm": optax.tree.norm(grads)}
        return TrainState(state.step + 1, params, state.extra, opt_state, rng), metrics

    return data_parallel_step(per_device, mesh, keys, conv_compiler_options())


def prior_held_out_loss(graphdef: nnx.GraphDef):
    """(params, extra, batch) -> the prior's mean negative log-likelihood (nats per token) of held-out maps,
    without dropout."""

    def loss(params, extra, batch):
        return prior_nll(model_of(graphdef, params, extra), batch, deterministic=True).mean()

    return loss


def prior_training(config: RunConfig, level: str, part: str) -> StageTraining:
    """The shared loop's description of one prior stage (config already resolved)."""
    prior = prior_config(config, level)
    if prior.cond_kind == "quantized_vector":
        raise ConfigError(
            f"prior_{level}.cond_kind: 'quantized_vector' (the authors' top prior) runs imported weights (tmnet "
            "import-checkpoint) but is not trained here; train with cond_kind 'vector'"
        )
    return StageTraining(
        name=prior_stage(level, part),
        train=config.prior_top_train if level == "top" else config.prior_bottom_train,
        optimizer=config.prior_optimizer,
        init_model=lambda rngs: build_prior(config, level, rngs),
        make_step=partial(
            make_prior_step, keys=("codes", "cond", "image") if image_guided(config, level) else ("codes", "cond")
        ),
        examples_per_item=prior.height * prior.width,
        unit="tokens",
        held_out_loss=prior_held_out_loss,
        compiler_options=conv_compiler_options(),
    )


def train_prior(
    config: RunConfig,
    dataset: Dataset,
    workdir: str | Path,
    level: str,
    part: str,
    *,
    encoded=None,
    mesh=None,
    progress: bool = True,
) -> dict:
    """Train (or resume) one prior on the encoded training maps; see `run_stage` for what it returns."""
    index, train, test = prior_sources(workdir, dataset, level, part, encoded, config)
    cond_dim = int(train[0]["cond"].shape[-1]) if level == "top" else 0
    if image_guided(config, level):
        cond_dim += config.image_condition.image_dim
    config = resolve_prior(config, index, level, cond_dim)
    return run_stage(
        prior_training(config, level, part), config, train, workdir, mesh=mesh, progress=progress, held_out=test
    )
