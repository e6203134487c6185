"""The PartVAE stages: one PartVAE per part group under RUN/part_vae/<group>/.

Groups come from `part_groups(category, share)`: with sharing (the default) the
left / right and numbered copies of a part share one model (chair: back, seat,
leg_ver for the four legs, hand for the two arms), otherwise every part has its
own. Each group trains on the normalised ACAP features of its parts in the
training split with the shared loop (data-parallel step under `jax.shard_map`).

After the groups, RUN/part_vae/ holds what later stages and generation need
without the data set: `normalizer.json` (the data set's feature ranges),
`groups.json` (group -> parts, and the groups that had no training parts) and
`latents.npz` (shape name -> (n, d) posterior means of every part, zeros for
absent parts; train and test shapes), the SP-VAE's input.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np
import optax
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import PartFeatureSource
from tmnet_jax.geometry.categories import part_groups
from tmnet_jax.models.part_vae import part_vae_losses
from tmnet_jax.models.part_vaes import PartVAEs
from tmnet_jax.models.pure import model_of
from tmnet_jax.progress import Progress
from tmnet_jax.runs.config import ConfigError, RunConfig, check_dataset
from tmnet_jax.runs.layout import RunLayout, group_stage
from tmnet_jax.runs.restore import build_part_vae, load_part_vaes
from tmnet_jax.train.loop import StageTraining, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState
from tmnet_jax.train.steps import data_parallel_step, finish_step


def make_part_vae_step(graphdef: nnx.GraphDef, tx: optax.GradientTransformation, mesh) -> Any:
    """The compiled data-parallel step: (TrainState, {"features": (B, N, 9)}) -> (TrainState, metrics)."""

    def per_device(state: TrainState, features):
        key, rng = state.next_key()
        key = jax.random.fold_in(key, jax.lax.axis_index(DATA_AXIS))  # other noise on every device
        config = model_of(graphdef, state.params, state.extra).config

        def loss_fn(params):
            recon, mu, logvar = model_of(graphdef, params, state.extra)(features, key)
            losses = part_vae_losses(recon, features, mu, logvar, config, state.step)
            return losses["loss"], losses

        grads, losses = jax.grad(loss_fn, has_aux=True)(state.params)
        return finish_step(tx, state, grads, losses, rng)

    return data_parallel_step(per_device, mesh, ("features",))


def part_vae_held_out_loss(graphdef: nnx.GraphDef):
    """(params, extra, {"features"}) -> the mean reconstruction error (summed squared error per part) of held-out
    parts, decoded from a fixed noise key (early stopping watches it; the KL term anneals, so it is left out)."""

    def loss(params, extra, batch):
        model = model_of(graphdef, params, extra)
        recon, mu, logvar = model(batch["features"], jax.random.key(0))
        return part_vae_losses(recon, batch["features"], mu, logvar, model.config, 0)["reconstruction"]

    return loss


def mean_features(source: PartFeatureSource) -> np.ndarray:
    """(N, 9) mean normalised features of a source's parts (the decoder's initial output)."""
    return np.mean([source[i]["features"] for i in range(len(source))], axis=0)


def part_vae_training(config: RunConfig, group: str, mean: np.ndarray | None = None) -> StageTraining:
    """The shared loop's description of one group's PartVAE (decoder starting at `mean` features)."""
    return StageTraining(
        name=group_stage(group),
        train=config.part_vae_train,
        optimizer=config.part_vae_optimizer,
        init_model=lambda rngs: build_part_vae(config, rngs, mean),
        make_step=make_part_vae_step,
        unit="parts",
        held_out_loss=part_vae_held_out_loss,
    )


def train_part_vaes(
    config: RunConfig,
    dataset: Dataset,
    workdir: str | Path,
    *,
    groups: list[str] | None = None,
    mesh=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Train (or resume) every group's PartVAE (or only `groups`), then write RUN/part_vae/latents.npz.

    Returns {"groups": {group: run_stage summary}, "skipped": groups without training parts, "latents": path}.
    """
    check_dataset(config, dataset, patches=False)
    all_groups = part_groups(config.category, config.part_vae_share)
    unknown = sorted(set(groups or []) - set(all_groups))
    if unknown:
        raise ConfigError(f"unknown part group(s) {', '.join(unknown)}; groups: {', '.join(all_groups)}")
    layout = RunLayout(workdir)
    lead = jax.process_index() == 0
    if lead:
        layout.write_normalizer(dataset.normalizer)
    summaries, skipped = {}, []
    for group, parts in all_groups.items():
        if groups is not None and group not in groups:
            continue
        source = PartFeatureSource(dataset, "train", list(parts))
        if len(source) == 0:
            skipped.append(group)
            continue
        summaries[group] = run_stage(
            part_vae_training(config, group, mean_features(source)),
            config,
            source,
            workdir,
            mesh=mesh,
            progress=progress,
            held_out=PartFeatureSource(dataset, "test", list(parts)),
        )
    trained = [g for g in all_groups if layout.has_stage(group_stage(g))]
    if lead:
        layout.write_groups(config.part_vae_share, all_groups, trained)
    latents = None
    if lead and (groups is None or set(trained) >= set(all_groups) - set(skipped)):
        latents = layout.write_part_latents(part_latents(load_part_vaes(workdir), dataset, progress=progress))
    return {"groups": summaries, "skipped": skipped, "latents": str(latents) if latents else None}


def part_latents(vaes: PartVAEs, dataset: Dataset, progress: bool = True) -> dict[str, np.ndarray]:
    """shape name -> (n, d) posterior means of every shape of the data set (what RUN/part_vae/latents.npz holds)."""
    out = {}
    bar = Progress(len(dataset.shapes), label="part latents", enabled=progress)
    for shape in dataset.shapes:
        g = dataset.geometry(shape)
        out[shape] = vaes.encode(
            dataset.normalizer.normalize(g["features"]).astype(np.float32), g["exists"].astype(bool)
        )
        bar.update(1)
    bar.close()
    return out
