"""Each stage's model: how it is built from the run config, and restored from RUN for inference.

The builders are shared by training (a fresh model) and restoring (an abstract
model, `abstract_model`, filled from the checkpoint's `model` item: parameters
and extra variables only, no optimizer state). Restoring works in a fresh
process, without the data set and without the training code (no optax).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, TypeVar

import jax
import numpy as np
from flax import nnx

from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.models.abstract import abstract_model
from tmnet_jax.models.atlas_vae import make_texture_vae
from tmnet_jax.models.image_prior import ImageEncoder, ImagePrior
from tmnet_jax.models.part_vae import PartVAE
from tmnet_jax.models.part_vaes import PartVAEs
from tmnet_jax.models.pixelsnail import PixelSNAIL, PixelSNAILConfig
from tmnet_jax.models.pure import abstract_like, model_of, split_model
from tmnet_jax.models.sp_vae import SPVAE
from tmnet_jax.models.texture_vae import TextureVAE
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.layout import SP_VAE, TEXTURE_VAE, RunLayout, group_stage, prior_stage, texture_vae_stage
from tmnet_jax.runs.priors import PriorPlan

M = TypeVar("M", bound=nnx.Module)


def build_part_vae(config: RunConfig, rngs: nnx.Rngs, mean_features: np.ndarray | None = None) -> PartVAE:
    """A PartVAE of the run's sizes (decoder starting at `mean_features` (N, 9) when given)."""
    return PartVAE(config.part_vae, config.category, rngs, mean_features)


def build_sp_vae(config: RunConfig, rngs: nnx.Rngs, stats: dict[str, np.ndarray] | None = None) -> SPVAE:
    """An SP-VAE for the run's category and PartVAE latent size (statistics installed when given)."""
    model = SPVAE(config.sp_vae, get_category(config.category).num_parts, config.part_vae.latent, rngs)
    if stats is not None:
        model.set_statistics(stats)
    return model


def build_texture_vae(config: RunConfig, rngs: nnx.Rngs) -> TextureVAE:
    """The run's TextureVAE: over the six patches, or over the whole atlas (`texture_vae.layout`)."""
    return make_texture_vae(config.texture_vae, rngs)


def prior_config(config: RunConfig, level: str) -> PixelSNAILConfig:
    """The PixelSNAILConfig of a level: "top", or a map-conditioned level ("bottom", and "middle" for whole atlases,
    which has the bottom prior's sizes)."""
    return config.prior_top if level == "top" else config.prior_bottom


def resolve_prior(config: RunConfig, index: dict, level: str, cond_dim: int) -> RunConfig:
    """The run config with the level's PixelSNAILConfig fitted to the encoded maps (RUN/encoded/index.json): the
    top prior conditioned on a vector of cond_dim, a lower level on the map of the level above it."""
    levels = index.get("levels", ["top", "bottom"])
    h, w = index[f"{level}_shape"]
    if level == "top":
        kind = "quantized_vector" if config.prior_top.cond_kind == "quantized_vector" else "vector"
        prior = dataclasses.replace(
            config.prior_top, height=h, width=w, n_codes=index["n_codes"], cond_kind=kind, cond_dim=cond_dim
        )
        return dataclasses.replace(config, prior_top=prior)
    ah, aw = index[f"{levels[levels.index(level) - 1]}_shape"]
    prior = dataclasses.replace(
        config.prior_bottom,
        height=h,
        width=w,
        n_codes=index["n_codes"],
        cond_kind="top_map",
        top_height=ah,
        top_width=aw,
    )
    return dataclasses.replace(config, prior_bottom=prior)


def image_guided(config: RunConfig, level: str) -> bool:
    """Whether the run's prior of `level` is image-guided (an `ImagePrior`): the top priors with image_condition."""
    return level == "top" and config.image_condition.enabled


def build_prior(config: RunConfig, level: str, rngs: nnx.Rngs) -> PixelSNAIL | ImagePrior:
    """The prior of a level, from a resolved run config: a PixelSNAIL, or for image-guided top priors an
    ImagePrior (with the learned image encoder, or none for VGG16 features)."""
    prior = PixelSNAIL(prior_config(config, level), rngs)
    if not image_guided(config, level):
        return prior
    image = config.image_condition
    encoder = ImageEncoder(image.encoder_channels, image.feature_dim, rngs) if image.features == "learned" else None
    return ImagePrior(prior, encoder)


def load_stage_model(
    workdir: str | Path,
    stage: str,
    build: Callable[[RunConfig, nnx.Rngs], M],
    step: int | None = None,
    hint: str = "train this stage first",
) -> tuple[M, RunConfig, int]:
    """(model, run config, checkpoint step) of RUN/<stage>: the resolved config.json, a model built
    abstractly by `build(config, rngs)` and the checkpoint's `model` item (newest, or `step`), on the first
    local device."""
    layout = RunLayout(workdir)
    config = layout.read_stage_config(stage, hint)
    graphdef, params, extra = split_model(abstract_model(lambda rngs: build(config, rngs)))
    device = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    checkpoints = Checkpoints(layout.checkpoints_dir(stage), read_only=True)
    try:
        params, extra, step = checkpoints.restore_model(
            abstract_like(params, device), abstract_like(extra, device), step
        )
    finally:
        checkpoints.close()
    return model_of(graphdef, params, extra), config, step


def load_part_vaes(workdir: str | Path) -> PartVAEs:
    """Every trained group of RUN/part_vae/ (with groups.json and normalizer.json)."""
    layout = RunLayout(workdir)
    info = layout.read_groups()
    models: dict[str, PartVAE] = {}
    config: RunConfig | None = None
    for group in info["trained"]:
        models[group], config, _ = load_stage_model(
            workdir,
            group_stage(group),
            build_part_vae,
            hint="train the PartVAEs first (tmnet train part-vae)",
        )
    if not models:
        raise TmnetError(f"{layout.groups_path.parent}: no trained PartVAE")
    assert config is not None  # set with the first model
    parts = get_category(config.category).parts
    part_group = {parts.index(p): g for g, members in info["groups"].items() if g in models for p in members}
    return PartVAEs(config.category, models, part_group, layout.read_normalizer())


def load_sp_vae(workdir: str | Path, step: int | None = None) -> tuple[SPVAE, RunConfig, int]:
    """(model with its statistics, run config, checkpoint step) of RUN/sp_vae."""
    return load_stage_model(
        workdir,
        SP_VAE,
        build_sp_vae,
        step,
        hint="train the SP-VAE first (tmnet train sp-vae)",
    )


def load_texture_vae(workdir: str | Path, step: int | None = None) -> tuple[TextureVAE, RunConfig, int]:
    """(model, run config, checkpoint step) of RUN/texture_vae."""
    return load_stage_model(
        workdir,
        TEXTURE_VAE,
        build_texture_vae,
        step,
        hint="train the TextureVAE first (tmnet train texture-vae)",
    )


def load_texture_vaes(workdir: str | Path) -> tuple[TextureVAEs, RunConfig]:
    """(every TextureVAE of RUN, the run config they were trained with): RUN/texture_vae (one for every part) or
    RUN/texture_vae/<part> (one per part, with RUN/texture_vae/parts.json naming the parts that had training data)."""
    layout = RunLayout(workdir)
    hint = "train the TextureVAE first (tmnet train texture-vae)"
    config = layout.read_stage_config(TEXTURE_VAE, hint)
    if config.texture_vaes == "shared":
        model, config, step = load_texture_vae(workdir)
        return TextureVAEs.shared(model, get_category(config.category).parts, step), config
    info = layout.read_texture_parts()
    models: dict[str, TextureVAE] = {}
    steps: dict[str, int] = {}
    for part in info["trained"]:
        models[part], config, steps[part] = load_stage_model(
            workdir, texture_vae_stage(part), build_texture_vae, hint=hint
        )
    if not models:
        raise TmnetError(f"{layout.texture_parts_path}: no part's TextureVAE was trained")
    parts = get_category(config.category).parts
    seed = PriorPlan.of(config).seed_name
    return TextureVAEs(models, parts, seed if seed in models else next(iter(models)), steps), config


def load_prior(
    workdir: str | Path, level: str, part: str, step: int | None = None
) -> tuple[PixelSNAIL | ImagePrior, RunConfig, int]:
    """(model, resolved run config, checkpoint step) of RUN/pixelsnail_<level>_<part>."""
    return load_stage_model(
        workdir,
        prior_stage(level, part),
        lambda c, rngs: build_prior(c, level, rngs),
        step,
        hint=f"train it first (tmnet train pixelsnail --level {level} --part {part})",
    )
