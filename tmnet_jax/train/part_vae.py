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

import json
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx
from jax.sharding import PartitionSpec as P

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import PartFeatureSource
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json, atomic_write_npz, read_npz
from tmnet_jax.geometry.acap import FeatureNormalizer, reconstruct_vertices
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.categories import part_groups
from tmnet_jax.models.part_vae import PartVAE, part_vae_losses
from tmnet_jax.progress import Progress
from tmnet_jax.train.config import ConfigError, RunConfig
from tmnet_jax.train.loop import Stage, load_stage_model, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.state import TrainState, model_of, split_model
from tmnet_jax.train.steps import finish_step

STAGE = "part_vae"
LATENTS = "latents.npz"


def group_stage_name(group: str) -> str:
    """part_vae/<group>: the stage folder of one part group."""
    return f"{STAGE}/{group}"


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

    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(DATA_AXIS)), out_specs=(P(), P()))
    return jax.jit(lambda state, batch: sharded(state, batch["features"]), donate_argnums=0)


def mean_features(source: PartFeatureSource) -> np.ndarray:
    """(N, 9) mean normalised features of a source's parts (the decoder's initial output)."""
    return np.mean([source[i]["features"] for i in range(len(source))], axis=0)


def part_stage(config: RunConfig, group: str, mean: np.ndarray | None = None) -> Stage:
    """The shared loop's description of one group's PartVAE (decoder starting at `mean` features)."""
    return Stage(
        name=group_stage_name(group),
        train=config.part_vae_train,
        optimizer=config.part_vae_optimizer,
        init_model=lambda rngs: PartVAE(config.part_vae, config.category, rngs, mean),
        make_step=make_part_vae_step,
        unit="parts",
    )


def _check_category(config: RunConfig, dataset: Dataset) -> None:
    if dataset.category != config.category:
        raise ConfigError(f"{dataset.root}: a {dataset.category} data set but the config's category is {config.category}")


def train_part_vaes(config: RunConfig, dataset: Dataset, workdir: str | Path, *, groups: list[str] | None = None,
                    mesh=None, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) every group's PartVAE (or only `groups`), then write RUN/part_vae/latents.npz.

    Returns {"groups": {group: run_stage summary}, "skipped": groups without training parts, "latents": path}.
    """
    _check_category(config, dataset)
    all_groups = part_groups(config.category, config.part_vae_share)
    unknown = sorted(set(groups or []) - set(all_groups))
    if unknown:
        raise ConfigError(f"unknown part group(s) {', '.join(unknown)}; groups: {', '.join(all_groups)}")
    root = Path(workdir) / STAGE
    lead = jax.process_index() == 0
    if lead:
        root.mkdir(parents=True, exist_ok=True)
        atomic_write_json(root / "normalizer.json", dataset.normalizer.to_dict())
    summaries, skipped = {}, []
    for group, parts in all_groups.items():
        if groups is not None and group not in groups:
            continue
        source = PartFeatureSource(dataset, "train", list(parts))
        if len(source) == 0:
            skipped.append(group)
            continue
        summaries[group] = run_stage(part_stage(config, group, mean_features(source)), config, source, workdir, mesh=mesh, progress=progress)
    trained = [g for g in all_groups if (root / g / "config.json").exists()]
    if lead:
        atomic_write_json(root / "groups.json", {"share": config.part_vae_share, "groups": all_groups, "trained": trained,
                                                 "skipped": [g for g in all_groups if g not in trained]})
    latents = None
    if lead and (groups is None or set(trained) >= set(all_groups) - set(skipped)):
        latents = write_part_latents(load_part_vaes(workdir), dataset, root / LATENTS, progress=progress)
    return {"groups": summaries, "skipped": skipped, "latents": str(latents) if latents else None}


@dataclass
class PartVAEs:
    """The trained PartVAEs of a run: one model per group, which group models each part, the feature
    normaliser and the run config (what generation needs, read from RUN/part_vae/ only)."""

    config: RunConfig
    models: dict[str, PartVAE]
    part_group: dict[int, str]
    normalizer: FeatureNormalizer

    @property
    def latent(self) -> int:
        return self.config.part_vae.latent

    def encode(self, part_features: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Normalised features (n, N, 9) of one shape -> posterior means (n, d) (zeros for absent parts
        or parts whose group had no training data)."""
        out = np.zeros((len(exists), self.latent), np.float32)
        for part in np.flatnonzero(exists):
            group = self.part_group.get(int(part))
            if group is not None:
                out[part] = np.asarray(_encode(*split_model(self.models[group]), jnp.asarray(part_features[part][None])))[0]
        return out

    def decode(self, latents: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Latents (n, d) -> normalised features (n, N, 9) (zeros for absent or unmodelled parts)."""
        n_vertices = next(iter(self.models.values())).num_vertices
        out = np.zeros((len(exists), n_vertices, 9), np.float32)
        for part in np.flatnonzero(exists):
            group = self.part_group.get(int(part))
            if group is not None:
                out[part] = np.asarray(_decode(*split_model(self.models[group]), jnp.asarray(latents[part][None])))[0]
        return out

    def vertices(self, features: np.ndarray, centers: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Normalised features (n, N, 9) -> vertices (n, N, 3) with each present part's vertex mean at its center."""
        box = template_box(self.config.category)
        out = np.zeros(features.shape[:2] + (3,))
        for part in np.flatnonzero(exists):
            out[part] = reconstruct_vertices(self.normalizer.denormalize(features[part]), center=centers[part], box=box)
        return out


@partial(jax.jit, static_argnums=0)
def _encode(graphdef, params, extra, features):
    return model_of(graphdef, params, extra).encode(features)[0]


@partial(jax.jit, static_argnums=0)
def _decode(graphdef, params, extra, z):
    return model_of(graphdef, params, extra).decode(z)


def load_part_vaes(workdir: str | Path) -> PartVAEs:
    """Every trained group of RUN/part_vae/ (model parameters only); works in a fresh process."""
    root = Path(workdir) / STAGE
    groups_path = root / "groups.json"
    if not groups_path.exists():
        raise TmnetError(f"{groups_path}: missing; train the PartVAEs first (tmnet train part-vae)")
    info = json.loads(groups_path.read_text())
    models, config = {}, None
    for group in info["trained"]:
        models[group], config, _ = load_stage_model(
            workdir, group_stage_name(group), lambda c: PartVAE(c.part_vae, c.category, nnx.Rngs(0)),
            hint="train the PartVAEs first (tmnet train part-vae)")
    if not models:
        raise TmnetError(f"{root}: no trained PartVAE")
    from tmnet_jax.geometry.categories import get_category

    parts = get_category(config.category).parts
    part_group = {parts.index(p): g for g, members in info["groups"].items() if g in models for p in members}
    normalizer = FeatureNormalizer.from_dict(json.loads((root / "normalizer.json").read_text()))
    return PartVAEs(config, models, part_group, normalizer)


def write_part_latents(vaes: PartVAEs, dataset: Dataset, path: Path, progress: bool = True) -> Path:
    """RUN/part_vae/latents.npz: shape name -> (n, d) posterior means of every shape of the data set."""
    out = {}
    bar = Progress(len(dataset.shapes), label="part latents", enabled=progress)
    for shape in dataset.shapes:
        g = dataset.geometry(shape)
        out[shape] = vaes.encode(dataset.normalizer.normalize(g["features"]).astype(np.float32), g["exists"].astype(bool))
        bar.update(1)
    bar.close()
    atomic_write_npz(path, **out)
    return path


def read_part_latents(workdir: str | Path) -> dict[str, np.ndarray]:
    """shape name -> (n, d) part latents of RUN/part_vae/latents.npz."""
    path = Path(workdir) / STAGE / LATENTS
    if not path.exists():
        raise TmnetError(f"{path}: missing; train the PartVAEs first (tmnet train part-vae)")
    return read_npz(path)


def evaluate_part_vaes(vaes: PartVAEs, dataset: Dataset, split: str = "test") -> dict[str, Any]:
    """Held-out reconstruction of every present part of `split` through its group's PartVAE (posterior mean).

    vertex_error: mean distance between decoded and registered vertices, as a fraction of the part's
    bounding-box diagonal, with the decoded part placed at the registered part's vertex mean;
    roundtrip_error: the same for the registered features without the network (the floor set by
    features -> vertices); feature_mse: per normalised feature. Per group and over all parts.
    """
    box = template_box(vaes.config.category)
    rows: dict[str, list[tuple[float, float, float]]] = {}
    for shape in dataset.split(split):
        g = dataset.geometry(shape)
        exists = g["exists"].astype(bool)
        features = dataset.normalizer.normalize(g["features"]).astype(np.float32)
        decoded = vaes.decode(vaes.encode(features, exists), exists)
        for part in np.flatnonzero(exists):
            group = vaes.part_group.get(int(part))
            if group is None:
                continue
            truth = g["vertices"][part].astype(np.float64)
            center = truth.mean(0)
            diag = float(np.linalg.norm(truth.max(0) - truth.min(0)))
            rebuilt = reconstruct_vertices(vaes.normalizer.denormalize(decoded[part]), center=center, box=box)
            floor = reconstruct_vertices(g["features"][part], center=center, box=box)
            rows.setdefault(group, []).append((
                float(np.linalg.norm(rebuilt - truth, axis=1).mean()) / diag,
                float(np.linalg.norm(floor - truth, axis=1).mean()) / diag,
                float(np.mean((decoded[part] - features[part]) ** 2))))
    if not rows:
        raise ConfigError(f"{dataset.root}: split {split!r} has no parts the PartVAEs model")

    def summary(values):
        a = np.asarray(values)
        return {"parts": len(a), "vertex_error": float(a[:, 0].mean()), "vertex_error_max": float(a[:, 0].max()),
                "roundtrip_error": float(a[:, 1].mean()), "feature_mse": float(a[:, 2].mean())}

    return {"split": split, **summary([r for v in rows.values() for r in v]),
            "groups": {g: summary(v) for g, v in rows.items()}}
