"""The SP-VAE stage (RUN/sp_vae/): structure codes plus PartVAE latents of whole shapes.

Reads the part latents the PartVAE stage wrote (RUN/part_vae/latents.npz), the
structure codes of the data set's training shapes, computes the per-part
standardisation statistics on the training split (saved in the model as
`Statistic` variables) and trains with the shared loop (data-parallel step
under `jax.shard_map`). Held-out evaluation here is on the codes (existence and
relation accuracy, center error, latent error); the geometric evaluation
(decoded meshes, Chamfer) is `tmnet_jax.pipeline.geometry_eval`.
"""

from __future__ import annotations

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
from tmnet_jax.data.loaders import StructureSource
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.models.sp_vae import SPVAE, ShapeCode, shape_statistics, sp_vae_losses
from tmnet_jax.train.config import ConfigError, RunConfig
from tmnet_jax.train.loop import Stage, load_stage_model, run_stage
from tmnet_jax.train.mesh import DATA_AXIS
from tmnet_jax.train.part_vae import LATENTS
from tmnet_jax.train.part_vae import STAGE as PART_STAGE
from tmnet_jax.train.state import TrainState, model_of, split_model
from tmnet_jax.train.steps import finish_step

STAGE = "sp_vae"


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

    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P(DATA_AXIS), P(DATA_AXIS)), out_specs=(P(), P()))
    return jax.jit(lambda state, batch: sharded(state, batch["latents"], batch["structure"]), donate_argnums=0)


def build_sp_vae(config: RunConfig, stats: dict[str, np.ndarray] | None = None, rngs: nnx.Rngs | None = None) -> SPVAE:
    """An SP-VAE for the run's category and PartVAE latent size (statistics installed when given)."""
    model = SPVAE(config.sp_vae, get_category(config.category).num_parts, config.part_vae.latent,
                  rngs if rngs is not None else nnx.Rngs(0))
    if stats is not None:
        model.set_statistics(stats)
    return model


def sp_stage(config: RunConfig, stats: dict[str, np.ndarray]) -> Stage:
    """The shared loop's description of the SP-VAE stage."""
    return Stage(name=STAGE, train=config.sp_vae_train, optimizer=config.sp_vae_optimizer,
                 init_model=lambda rngs: build_sp_vae(config, stats, rngs), make_step=make_sp_vae_step, unit="shapes")


def structure_source(dataset: Dataset, workdir: str | Path, split: str = "train") -> StructureSource:
    """Shapes of `split` with their part latents from RUN/part_vae/latents.npz."""
    path = Path(workdir) / PART_STAGE / LATENTS
    if not path.exists():
        raise ConfigError(f"{path}: missing; train the PartVAEs first (tmnet train part-vae)")
    return StructureSource(dataset, split, latents=path)


def training_statistics(source: StructureSource) -> dict[str, np.ndarray]:
    """`shape_statistics` of every example of a StructureSource."""
    items = [source[i] for i in range(len(source))]
    return shape_statistics(np.stack([x["latents"] for x in items]), np.stack([x["structure"] for x in items]))


def train_sp_vae(config: RunConfig, dataset: Dataset, workdir: str | Path, *, mesh=None, progress: bool = True) -> dict:
    """Train (or resume) the SP-VAE on the training shapes; see `run_stage` for what it returns."""
    if dataset.category != config.category:
        raise ConfigError(f"{dataset.root}: a {dataset.category} data set but the config's category is {config.category}")
    source = structure_source(dataset, workdir, "train")
    latent = int(source[0]["latents"].shape[-1])
    if latent != config.part_vae.latent:
        raise ConfigError(f"{Path(workdir) / PART_STAGE / LATENTS}: part latents have {latent} values but "
                          f"part_vae.latent is {config.part_vae.latent}; use the PartVAEs' config")
    return run_stage(sp_stage(config, training_statistics(source)), config, source, workdir, mesh=mesh, progress=progress)


def load_sp_vae(workdir: str | Path, step: int | None = None) -> tuple[SPVAE, RunConfig, int]:
    """(model with its statistics, run config, checkpoint step) of RUN/sp_vae; works in a fresh process."""
    return load_stage_model(workdir, STAGE, build_sp_vae, step, hint="train the SP-VAE first (tmnet train sp-vae)")


@partial(jax.jit, static_argnums=0)
def _encode(graphdef, params, extra, latents, structure):
    return model_of(graphdef, params, extra).encode(latents, structure)[0]


@partial(jax.jit, static_argnums=0)
def _decode(graphdef, params, extra, z):
    return model_of(graphdef, params, extra).decode(z)


def encode_shapes(model: SPVAE, latents: np.ndarray, structure: np.ndarray) -> np.ndarray:
    """Part latents (B, n, d) and structure codes (B, n, 2n+9) -> posterior means (B, L)."""
    return np.asarray(_encode(*split_model(model), jnp.asarray(latents, jnp.float32), jnp.asarray(structure, jnp.float32)))


def decode_shapes(model: SPVAE, z: np.ndarray) -> ShapeCode:
    """Shape latents (B, L) -> ShapeCode of NumPy arrays (binary entries as probabilities)."""
    code = _decode(*split_model(model), jnp.asarray(z, jnp.float32))
    return jax.tree.map(np.asarray, code)


def evaluate_sp_vae(model: SPVAE, source: StructureSource) -> dict[str, Any]:
    """Code-level reconstruction of held-out shapes through the posterior mean.

    exists_accuracy: over all parts; relation_accuracy: supports / supported-by / symmetric
    flags of existing parts (thresholded at 0.5); center_error: mean distance between decoded and
    true centers of existing parts (world units); latent_rmse: of existing parts, in PartVAE latent units.
    """
    if len(source) == 0:
        raise ConfigError("no shapes to evaluate")
    items = [source[i] for i in range(len(source))]
    latents = np.stack([x["latents"] for x in items])
    structure = np.stack([x["structure"] for x in items])
    code = decode_shapes(model, encode_shapes(model, latents, structure))
    layout = StructureLayout(structure.shape[1])
    exists = structure[..., 0] > 0.5
    flags = np.zeros(layout.size, bool)
    flags[layout.supports] = flags[layout.supported_by] = True
    flags[layout.symmetric] = True
    relation_ok = (code.structure[..., flags] > 0.5) == (structure[..., flags] > 0.5)
    center_err = np.linalg.norm(code.structure[..., layout.center] - structure[..., layout.center], axis=-1)
    return {
        "shapes": len(items),
        "exists_accuracy": float(((code.exists > 0.5) == exists).mean()),
        "relation_accuracy": float(relation_ok[exists].mean()),
        "center_error": float(center_err[exists].mean()),
        "latent_rmse": float(np.sqrt(((code.latents - latents) ** 2)[exists].mean())),
    }
