"""`import_checkpoint`: a reference PyTorch checkpoint written as a stage of a run (docs/reference.md).

The state dict is converted onto the module the run config describes (`tmnet_jax.models.convert`) and
written where training would have put it: RUN/<stage>/config.json (the resolved run config) and an orbax
checkpoint at step 0 whose `model` item is the converted weights, plus RUN/<stage>/import.json naming the
source file (its SHA-256), the reference and the kind. Loading, sampling and evaluation then use the stage
unchanged. Nothing is written when the file does not fit the config (every offending key is reported), and
a stage that already holds a checkpoint is never overwritten.

Imported stages are for inference: training refuses them (their optimizer state is not in the file).
"""

from __future__ import annotations

import dataclasses
import datetime
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json, file_digest
from tmnet_jax.geometry.acap import FeatureNormalizer
from tmnet_jax.geometry.categories import get_category, part_groups
from tmnet_jax.models.convert.geometry import convert_geovae, convert_spvae
from tmnet_jax.models.convert.pixelsnail import convert_pixelsnail
from tmnet_jax.models.convert.state_dict import ConversionError, read_state_dict
from tmnet_jax.models.convert.vqvae import convert_vqvae
from tmnet_jax.models.pixelsnail import PRESETS
from tmnet_jax.models.pure import split_model
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import ConfigError, RunConfig
from tmnet_jax.runs.layout import SP_VAE, TEXTURE_VAE, RunLayout, group_stage, prior_stage
from tmnet_jax.runs.priors import SEED
from tmnet_jax.runs.restore import prior_config

SOURCES = ("tmnet-pytorch", "rosinality")
KINDS = ("vqvae", "pixelsnail-top", "pixelsnail-bottom", "geovae", "spvae")


@dataclass(frozen=True)
class Imported:
    """What `import_checkpoint` wrote: the stage, its folder and the number of values converted."""

    stage: str
    folder: Path
    values: int


def _prior_for_state(config: RunConfig, level: str, state: dict[str, np.ndarray]) -> RunConfig:
    """The run config with the level's prior fitted to what the run resolves from its data at training time:
    the authors' top prior's condition size (and whether it has the fully connected layers, which they add
    exactly when the condition is larger than 64) is read from the state dict."""
    if level != "top" or config.prior_top.cond_kind != "quantized_vector":
        return config
    prior = config.prior_top
    if "linear1.weight" in state:
        cond_dim = int(np.shape(state["linear1.weight"])[1])
        others = PRESETS["tmnet-pytorch-top-others"]
        prior = dataclasses.replace(prior, cond_dim=cond_dim, cond_hidden=others.cond_hidden, cond_batchnorm=True)
    else:
        seed = PRESETS["tmnet-pytorch-top-seed"]
        prior = dataclasses.replace(prior, cond_dim=seed.cond_dim, cond_hidden=(), cond_batchnorm=False)
    return dataclasses.replace(config, prior_top=prior)


def convert(source: str, kind: str, state: dict[str, np.ndarray], config: RunConfig, name: str, **options):
    """(the converted module, the stage config) of a state dict of `kind` from `source`."""
    if source not in SOURCES:
        raise ConversionError(f"unknown reference {source!r}; expected one of: {', '.join(SOURCES)}")
    if kind not in KINDS:
        raise ConversionError(f"unknown kind {kind!r}; expected one of: {', '.join(KINDS)}")
    if kind in ("geovae", "spvae") and source != "tmnet-pytorch":
        raise ConversionError(f"{kind}: only the authors' code (--from tmnet-pytorch) has a geometry VAE")
    if kind == "vqvae":
        if config.texture_vaes != "shared":
            raise ConversionError("vqvae: import one VQ-VAE into a run with texture_vaes 'shared'")
        return convert_vqvae(state, config.texture_vae, source, name), config
    if kind.startswith("pixelsnail-"):
        level = kind.split("-")[1]
        config = _prior_for_state(config, level, state)
        prior = prior_config(config, level)
        return convert_pixelsnail(state, prior, source, name), config
    if kind == "geovae":
        return convert_geovae(state, config.part_vae, config.category, options.get("vertex_order"), name), config
    n = get_category(config.category).num_parts
    return convert_spvae(state, config.sp_vae, n, config.part_vae.latent, name), config


def stage_of(kind: str, config: RunConfig, part: str = SEED, group: str | None = None) -> str:
    """The run stage a checkpoint of `kind` becomes (priors: the prior key `part`; PartVAEs: `group`)."""
    if kind == "vqvae":
        return TEXTURE_VAE
    if kind.startswith("pixelsnail-"):
        return prior_stage(kind.split("-")[1], part)
    if kind == "geovae":
        if not group:
            raise TmnetError("geovae: name the PartVAE group it becomes (--group, e.g. back)")
        return group_stage(group)
    return SP_VAE


def import_checkpoint(
    source: str,
    kind: str,
    weights: str | Path,
    config: RunConfig,
    workdir: str | Path,
    *,
    part: str = SEED,
    group: str | None = None,
    vertex_order: np.ndarray | None = None,
    normalizer: FeatureNormalizer | None = None,
) -> Imported:
    """Convert the checkpoint `weights` (.npz of a state dict, or .pt / .pth with torch) of `kind` from `source`
    and write it as a stage of RUN (see the module docstring). A GeoVAE also records its group in
    RUN/part_vae/groups.json and needs the ACAP feature ranges its inputs were normalised with (`normalizer`, e.g.
    the prepared data set's) unless the run has them. ConversionError naming the file and every key that does not
    fit; TmnetError when the stage already has a checkpoint."""
    weights = Path(weights)
    if config.image_condition.enabled and kind.startswith("pixelsnail"):
        raise ConfigError(
            "image_condition.enabled: the reference priors are not image-guided; import with it off (the default)"
        )
    layout = RunLayout(workdir)
    stage = stage_of(kind, config, part, group)
    folder = layout.stage_dir(stage)
    if layout.checkpoints_dir(stage).is_dir() and any(layout.checkpoints_dir(stage).iterdir()):
        raise TmnetError(f"{folder}: already holds a checkpoint; import into a new --out")
    if kind == "geovae":
        groups = _check_group(config, group, layout, normalizer)
    state = read_state_dict(weights)
    model, stage_config = convert(source, kind, state, config, str(weights), vertex_order=vertex_order)
    _, params, extra = split_model(model)
    values = int(sum(np.size(x) for x in jax.tree.leaves((params, extra))))
    folder.mkdir(parents=True, exist_ok=True)
    layout.write_stage_config(stage, stage_config)
    checkpoints = Checkpoints(layout.checkpoints_dir(stage), keep=1)
    try:
        train = {"step": np.asarray(0, np.int32)}
        checkpoints.save({"params": params, "extra": extra}, train, {"imported": True}, 0)
        checkpoints.wait()
    finally:
        checkpoints.close()
    record = {
        "source": source,
        "kind": kind,
        "weights": str(weights.resolve()),
        "sha256": file_digest(weights),
        "values": values,
        "imported": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    atomic_write_json(layout.import_path(stage), record)
    if kind == "geovae":
        trained = layout.read_groups()["trained"] if layout.groups_path.exists() else []
        trained = [g for g in groups if g in set(trained) | {group}]
        layout.write_groups(config.part_vae_share, {g: list(m) for g, m in groups.items()}, trained)
        if normalizer is not None:
            layout.write_normalizer(normalizer)
    return Imported(stage, folder, values)


def _check_group(config: RunConfig, group: str | None, layout: RunLayout, normalizer) -> dict[str, tuple[str, ...]]:
    """The category's PartVAE groups, after checking that `group` is one and that the feature ranges are known."""
    groups = part_groups(config.category, config.part_vae_share)
    if group not in groups:
        raise TmnetError(f"geovae: --group must be one of {', '.join(groups)} ({config.category}), got {group!r}")
    if normalizer is None and not layout.normalizer_path.exists():
        raise TmnetError(
            "geovae: the ACAP feature ranges the GeoVAE's inputs were normalised with are needed: --data DATASET "
            "(the prepared data set of its training shapes, e.g. from tmnet data import-tmnet)"
        )
    if normalizer is not None and layout.normalizer_path.exists():
        if layout.read_normalizer().to_dict() != normalizer.to_dict():
            raise TmnetError(f"{layout.normalizer_path}: the run has other feature ranges than --data")
    return groups
