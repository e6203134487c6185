"""The SP-VAE stage (RUN/sp_vae/): structure codes plus PartVAE latents of whole shapes.

Reads the part latents the PartVAE stage wrote (RUN/part_vae/latents.npz), the
structure codes of the data set's training shapes, computes the per-part
standardisation statistics on the training split (saved in the model as
`Statistic` variables) and trains with the shared loop (data-parallel step
under `jax.shard_map`). Its held-out evaluation is `tmnet_jax.eval.stages`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np
import optax
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import StructureSource
from tmnet_jax.models.pure import model_of
from tmnet_jax.models.sp_vae import shape_statistics, sp_vae_losses
from tmnet_jax.runs.config import ConfigError, RunConfig, check_dataset
from tmnet_jax.runs.layout import SP_VAE, RunLayout
from tmnet_jax.runs.restore import build_sp_vae
from tmnet_jax.train.loop import StageTraining, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState
from tmnet_jax.train.steps import data_parallel_step, finish_step


def make_sp_vae_step(graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh) -> Any:
    """The compiled data-parallel step: (TrainState, {"latents", "structure"}) -> (TrainState, metrics)."""

    def per_device(state: TrainState, latents, structure):
        key, rng = state.next_key()
        key = jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))

        def loss_fn(params):
            model = model_of(graphdef, params, state.extra)
            output, mu, logvar = model(latents, structure, key)
            losses = sp_vae_losses(model, output, latents, structure, mu, logvar, state.step)
            return losses["loss"], losses

        grads, losses = jax.grad(loss_fn, has_aux=True)(state.params)
        return finish_step(tx, state, grads, losses, rng)

    return data_parallel_step(per_device, mesh, ("latents", "structure"))


def sp_vae_held_out_loss(graphdef: nnx.GraphDef):
    """(params, extra, {"latents", "structure"}) -> the SP-VAE's loss on held-out shapes without its KL term
    (weighted structure cross-entropy, continuous and latent errors), from a fixed noise key."""

    def loss(params, extra, batch):
        model = model_of(graphdef, params, extra)
        output, mu, logvar = model(batch["latents"], batch["structure"], jax.random.key(0))
        losses = sp_vae_losses(model, output, batch["latents"], batch["structure"], mu, logvar, 0)
        c = model.config
        return (
            c.binary_weight * losses["binary_ce"]
            + c.continuous_weight * losses["continuous"]
            + (c.latent_weight * losses["latent"])
        )

    return loss


def sp_vae_training(config: RunConfig, stats: dict[str, np.ndarray]) -> StageTraining:
    """The shared loop's description of the SP-VAE stage."""
    if config.sp_vae.batchnorm:
        raise ConfigError(
            "sp_vae.batchnorm: the authors' SP-VAE (BatchNorm) runs imported weights (tmnet import-checkpoint) but "
            "is not trained here; train with batchnorm false"
        )
    return StageTraining(
        name=SP_VAE,
        train=config.sp_vae_train,
        optimizer=config.sp_vae_optimizer,
        init_model=lambda rngs: build_sp_vae(config, rngs, stats),
        make_step=make_sp_vae_step,
        unit="shapes",
        held_out_loss=sp_vae_held_out_loss,
    )


def structure_source(dataset: Dataset, workdir: str | Path, split: str = "train") -> StructureSource:
    """Shapes of `split` with their part latents from RUN/part_vae/latents.npz."""
    path = RunLayout(workdir).latents_path
    if not path.exists():
        raise ConfigError(f"{path}: missing; train the PartVAEs first (tmnet train part-vae)")
    return StructureSource(dataset, split, latents=path)


def training_statistics(source: StructureSource) -> dict[str, np.ndarray]:
    """`shape_statistics` of every example of a StructureSource."""
    items = [source[i] for i in range(len(source))]
    return shape_statistics(np.stack([x["latents"] for x in items]), np.stack([x["structure"] for x in items]))


def train_sp_vae(config: RunConfig, dataset: Dataset, workdir: str | Path, *, mesh=None, progress: bool = True) -> dict:
    """Train (or resume) the SP-VAE on the training shapes; see `run_stage` for what it returns."""
    check_dataset(config, dataset, patches=False)
    source = structure_source(dataset, workdir, "train")
    latent = int(source[0]["latents"].shape[-1])
    if latent != config.part_vae.latent:
        raise ConfigError(
            f"{RunLayout(workdir).latents_path}: part latents have {latent} values but "
            f"part_vae.latent is {config.part_vae.latent}; use the PartVAEs' config"
        )
    held_out = structure_source(dataset, workdir, "test") if dataset.split("test") else None
    return run_stage(
        sp_vae_training(config, training_statistics(source)),
        config,
        source,
        workdir,
        mesh=mesh,
        progress=progress,
        held_out=held_out,
    )
