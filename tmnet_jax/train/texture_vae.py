"""The TextureVAE stage (RUN/texture_vae/): its data-parallel step and training.

The step is per-device code under `jax.shard_map` over the `data` axis: each
device runs forward and backward on its share of the batch, gradients and losses
are averaged (summed by shard_map's autodiff for the replicated parameters, then
divided by the device count; losses with `lax.pmean`), and the EMA codebook statistics (code counts and
sums) are summed (`lax.psum`) before the closed-form EMA update, so N devices
compute what one device computes on the whole batch (up to float summation
order). Dead codes are re-seeded from encoder outputs of the whole batch.
Its held-out evaluation is `tmnet_jax.eval.stages.evaluate_texture_vae`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import optax
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import TexturePatchSource
from tmnet_jax.models.conv import conv_compiler_options
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.models.texture_vae import LevelStats, apply_codebook_updates, perplexity, texture_losses
from tmnet_jax.runs.config import RunConfig, check_dataset
from tmnet_jax.runs.layout import TEXTURE_VAE, RunLayout, texture_vae_stage
from tmnet_jax.runs.restore import build_texture_vae
from tmnet_jax.train.loop import StageTraining, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState
from tmnet_jax.train.steps import data_parallel_step, device_mean_gradient, optimizer_update


def make_texture_step(graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh) -> Any:
    """The compiled data-parallel step: (TrainState, {"patches": (B, 6, l, l, C)}) -> (TrainState, metrics)."""

    def per_device(state: TrainState, patches):
        config = model_of(graphdef, state.params, state.extra).config

        def loss_fn(params):
            recon, commitment, stats = model_of(graphdef, params, state.extra)(patches)
            losses = texture_losses(recon, patches, commitment, config)
            return losses["loss"], (losses, stats)

        grads, (losses, stats) = jax.grad(loss_fn, has_aux=True)(state.params)
        grads = device_mean_gradient(grads)
        losses = jax.lax.pmean(losses, DATA_AXIS)
        stats = tuple(
            LevelStats(jax.lax.psum(s.counts, DATA_AXIS), jax.lax.psum(s.sums, DATA_AXIS), s.z) for s in stats
        )
        params, opt_state = optimizer_update(tx, state.params, state.opt_state, grads)
        key, rng = state.next_key()
        model = model_of(graphdef, params, state.extra)
        apply_codebook_updates(model, stats, key, axis_name=DATA_AXIS)
        _, _, extra = split_model(model)
        levels = {f"perplexity_{name}": perplexity(s.counts) for name, s in zip(config.levels, stats)}
        metrics = dict(losses, grad_norm=optax.tree.norm(grads), **levels)
        return TrainState(state.step + 1, params, extra, opt_state, rng), metrics

    return data_parallel_step(per_device, mesh, ("patches",), conv_compiler_options())


def texture_held_out_loss(graphdef: nnx.GraphDef):
    """(params, extra, {"patches"}) -> the TextureVAE's loss on held-out patches (L1, holes, seams, commitment;
    the codebooks are not updated)."""

    def loss(params, extra, batch):
        model = model_of(graphdef, params, extra)
        recon, commitment, _ = model(batch["patches"])
        return texture_losses(recon, batch["patches"], commitment, model.config)["loss"]

    return loss


def _reused_step(make_step):
    """make_step, returning one compiled step per (model structure, mesh): the parts' stages of a run with one
    TextureVAE per part have the same model and optimizer settings, so they share one compilation."""
    steps = {}

    def make(graphdef, tx, mesh):
        if (graphdef, mesh) not in steps:
            steps[graphdef, mesh] = make_step(graphdef, tx, mesh)
        return steps[graphdef, mesh]

    return make


def texture_vae_training(config: RunConfig, part: str | None = None, make_step=make_texture_step) -> StageTraining:
    """The shared loop's description of the TextureVAE of every part (part None) or of one part."""
    return StageTraining(
        name=texture_vae_stage(part),
        train=config.texture_train,
        optimizer=config.texture_optimizer,
        init_model=lambda rngs: build_texture_vae(config, rngs),
        make_step=make_step,
        examples_per_item=6,
        unit="patches",
        held_out_loss=texture_held_out_loss,
        compiler_options=conv_compiler_options(),
    )


def train_texture_vae(
    config: RunConfig, dataset: Dataset, workdir: str | Path, *, mesh=None, progress: bool = True
) -> dict:
    """Train (or resume) the TextureVAE on the data set's training parts; see `run_stage` for what it returns.

    With `texture_vaes` "per_part" (the paper's Algorithm 1), one TextureVAE per part, each on that part's
    training patches only, under RUN/texture_vae/<part>/ (RUN/texture_vae/config.json holds the run config); a part
    no training shape has is skipped. Returns
    {"parts": {part: run_stage's summary}, "trained": [...], "skipped": {part: why}} and writes
    RUN/texture_vae/parts.json."""
    check_dataset(config, dataset)
    if config.texture_vaes == "shared":
        return run_stage(
            texture_vae_training(config),
            config,
            TexturePatchSource(dataset, "train"),
            workdir,
            mesh=mesh,
            progress=progress,
            held_out=TexturePatchSource(dataset, "test"),
        )
    layout = RunLayout(workdir)
    if jax.process_index() == 0:
        layout.write_stage_config(TEXTURE_VAE, config)  # says which kind the run's TextureVAEs are
    summaries, skipped, make_step = {}, {}, _reused_step(make_texture_step)
    for part in dataset.parts:
        source = TexturePatchSource(dataset, "train", [part])
        if len(source) == 0:
            skipped[part] = "no training shape has this part"
            continue
        summaries[part] = run_stage(
            texture_vae_training(config, part, make_step),
            config,
            source,
            workdir,
            mesh=mesh,
            progress=progress,
            held_out=TexturePatchSource(dataset, "test", [part]),
        )
    if jax.process_index() == 0:
        layout.write_texture_parts(list(summaries), skipped)
    return {"parts": summaries, "trained": list(summaries), "skipped": skipped}
