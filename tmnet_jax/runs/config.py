"""Typed run configs: a config file fully describes a run.

A config file is a Python file whose `get_config()` returns a `RunConfig`
(like the Flax examples and big_vision, but with typed, frozen dataclasses).
The package ships five (`tmnet_jax/configs/`: tiny, chair, table, car, plane);
`load_config` takes one of those names or the path of any config file.
`override(config, ["texture_vae.n_codes=128", "texture_train.steps=50"])`
changes fields from the command line: values are parsed by the field's type,
unknown keys are errors that list the valid ones. `to_dict` / `from_dict`
give the resolved config as JSON (written to RUN/<stage>/config.json).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tmnet_jax.errors import TmnetError
from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.pixelsnail import PixelSNAILConfig, preset_config
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig

if TYPE_CHECKING:
    from tmnet_jax.data.dataset import Dataset


class ConfigError(TmnetError, ValueError):
    """A config file, key or value that cannot be used."""


@dataclass(frozen=True)
class OptimizerConfig:
    """The optax optimizer of a stage.

    name: "adam" or "adamw". learning_rate: peak learning rate.
    schedule: "constant" or "cosine" (decay to 0 over the stage's steps).
    warmup_steps: linear warm-up from 0. clip_norm: global-norm gradient clipping (0 = off).
    weight_decay: for adamw.
    """

    name: str = "adam"
    learning_rate: float = 3e-4
    schedule: str = "constant"
    warmup_steps: int = 0
    clip_norm: float = 0.0
    weight_decay: float = 0.0


@dataclass(frozen=True)
class StageConfig:
    """How long and how a training stage runs.

    batch_size: global batch (parts for the TextureVAE), divisible by the device count.
    steps: optimizer steps. seed: parameter / data-order seed.
    log_every, checkpoint_every: in steps. keep_checkpoints: the last K are kept.
    """

    batch_size: int = 8
    steps: int = 1000
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 200
    keep_checkpoints: int = 3


@dataclass(frozen=True)
class RunConfig:
    """A whole run.

    name: a label for the run. category: chair, table, car or plane.
    l: atlas patch size in texels (must match the data set).
    part_vae: the PartVAEs' sizes and losses (one model per part group);
        part_vae_share: left / right and numbered copies of a part share one
        PartVAE (chair: back, seat, legs, arms); part_vae_train and
        part_vae_optimizer: each PartVAE's stage.
    sp_vae, sp_vae_train, sp_vae_optimizer: the SP-VAE and its stage.
    texture_vae: the TextureVAE's sizes and losses; texture_train and
    texture_optimizer: its stage.
    prior_top, prior_bottom: the PixelSNAIL priors' sizes. Their grid (height,
        width, top_height, top_width), n_codes, cond_kind and cond_dim are set
        from the encoded maps when a prior stage starts (RUN/<stage>/config.json
        holds the resolved values). prior_top_train, prior_bottom_train,
        prior_optimizer: their stages (one per level and part group).
    """

    name: str = "run"
    category: str = "chair"
    l: int = 256
    part_vae: PartVAEConfig = field(default_factory=PartVAEConfig)
    part_vae_share: bool = True
    part_vae_train: StageConfig = field(default_factory=StageConfig)
    part_vae_optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    sp_vae: SPVAEConfig = field(default_factory=SPVAEConfig)
    sp_vae_train: StageConfig = field(default_factory=StageConfig)
    sp_vae_optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    texture_vae: TextureVAEConfig = field(default_factory=TextureVAEConfig)
    texture_train: StageConfig = field(default_factory=StageConfig)
    texture_optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    prior_top: PixelSNAILConfig = field(default_factory=lambda: preset_config("tmnet-top"))
    prior_bottom: PixelSNAILConfig = field(default_factory=lambda: preset_config("tmnet-bottom"))
    prior_top_train: StageConfig = field(default_factory=StageConfig)
    prior_bottom_train: StageConfig = field(default_factory=StageConfig)
    prior_optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    prior_geometry: str = "part_latent"


def paper_config(category: str, channels: int = 4) -> RunConfig:
    """The paper's sizes for a category (docs/models.md#sizes): TM-NET's PartVAE (latent 64, graph
    convolutions, 20k iterations) and SP-VAE (1024-512-256 -> 128, 120k iterations at batch 128);
    256 px patches -> 32 x 32 bottom and
    16 x 16 top maps, 256 codes x 64 dims; TextureVAE batch 120 for 400k iterations; PixelSNAIL
    top 200k and bottom 300k iterations at batch 6."""
    return RunConfig(
        name=category,
        category=category,
        l=256,
        part_vae=PartVAEConfig(conv="graph", channels=(9, 9, 9), latent=64, recon_weight=1.0, kl_weight=1e-3),
        part_vae_train=StageConfig(batch_size=32, steps=20_000, log_every=100, checkpoint_every=2000),
        part_vae_optimizer=OptimizerConfig(learning_rate=1e-3),
        sp_vae=SPVAEConfig(),
        sp_vae_train=StageConfig(batch_size=128, steps=120_000, log_every=100, checkpoint_every=5000),
        sp_vae_optimizer=OptimizerConfig(learning_rate=1e-3),
        texture_vae=TextureVAEConfig(channels=channels),
        texture_train=StageConfig(
            batch_size=120, steps=400_000, log_every=100, checkpoint_every=5000, keep_checkpoints=3
        ),
        texture_optimizer=OptimizerConfig(learning_rate=3e-4),
        prior_top_train=StageConfig(batch_size=6, steps=200_000, log_every=100, checkpoint_every=5000),
        prior_bottom_train=StageConfig(batch_size=6, steps=300_000, log_every=100, checkpoint_every=5000),
        prior_optimizer=OptimizerConfig(learning_rate=3e-4),
    )


def packaged_configs() -> list[str]:
    """Names of the configs that ship with the package (tmnet_jax/configs/<name>.py)."""
    folder = resources.files("tmnet_jax.configs")
    return sorted(
        entry.name[:-3] for entry in folder.iterdir() if entry.name.endswith(".py") and entry.name != "__init__.py"
    )


def config_source(name_or_path: str | Path) -> Path:
    """The file of a config: a packaged name (`tiny`, `chair`, ...) or a path; ConfigError when neither exists."""
    path = Path(name_or_path)
    if path.exists():
        return path
    if isinstance(name_or_path, str) and path.suffix == "" and "/" not in name_or_path:
        packaged = resources.files("tmnet_jax.configs") / f"{name_or_path}.py"
        if packaged.is_file():
            return Path(str(packaged))
        raise ConfigError(
            f"{name_or_path}: neither a config file nor a packaged config (packaged: {', '.join(packaged_configs())})"
        )
    raise ConfigError(f"{path}: config file does not exist")


def check_dataset(config: RunConfig, dataset: Dataset, patches: bool = True) -> None:
    """ConfigError when a data set's category (or, with `patches`, its patch size l) differs from the config's."""
    if patches and dataset.l != config.l:
        raise ConfigError(
            f"{dataset.root}: patches are {dataset.l} px but the config says l = {config.l} (set l={dataset.l})"
        )
    if dataset.category != config.category:
        raise ConfigError(
            f"{dataset.root}: a {dataset.category} data set but the config's category is {config.category}"
        )


def load_config(name_or_path: str | Path) -> RunConfig:
    """Run a config file's `get_config()`: a packaged name (`tiny`, `chair`, `table`, `car`, `plane`) or a
    file path; ConfigError naming the file when it is missing or wrong."""
    path = config_source(name_or_path)
    spec = importlib.util.spec_from_file_location(f"tmnet_config_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a config file is Python: report what went wrong in it
        raise ConfigError(f"{path}: cannot load ({type(exc).__name__}: {exc})") from None
    if not hasattr(module, "get_config"):
        raise ConfigError(f"{path}: defines no get_config()")
    config = module.get_config()
    if not isinstance(config, RunConfig):
        raise ConfigError(f"{path}: get_config() must return a RunConfig, got {type(config).__name__}")
    return config


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in fields(cls)}


def _parse(text: str, kind, key: str):
    origin = typing.get_origin(kind)
    if kind is bool:
        if text.lower() in ("1", "true", "yes", "on"):
            return True
        if text.lower() in ("0", "false", "no", "off"):
            return False
        raise ConfigError(f"{key}: expected true or false, got {text!r}")
    if origin in (tuple, list):
        (item_type, *_rest) = typing.get_args(kind) or (str,)
        items = [t for t in text.strip("()[] ").split(",") if t.strip()]
        return tuple(_parse(t.strip(), item_type, key) for t in items)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        if text.lower() in ("none", "null") and len(args) < len(typing.get_args(kind)):
            return None
        return _parse(text, args[0], key)
    try:
        return kind(text)
    except (TypeError, ValueError):
        raise ConfigError(f"{key}: expected {getattr(kind, '__name__', kind)}, got {text!r}") from None


def _set(obj, path: list[str], text: str, full_key: str):
    types_ = _field_types(type(obj))
    name = path[0]
    if name not in types_:
        raise ConfigError(f"unknown config key {full_key!r}: {type(obj).__name__} has {', '.join(types_)}")
    if len(path) == 1:
        if is_dataclass(getattr(obj, name)):
            raise ConfigError(
                f"{full_key} is a group; set one of its fields, e.g. "
                f"{full_key}.{fields(getattr(obj, name))[0].name}=..."
            )
        return replace(obj, **{name: _parse(text, types_[name], full_key)})
    child = getattr(obj, name)
    if not is_dataclass(child):
        raise ConfigError(f"unknown config key {full_key!r}: {name} has no fields")
    return replace(obj, **{name: _set(child, path[1:], text, full_key)})


def override(config: RunConfig, assignments: list[str]) -> RunConfig:
    """Apply `key.sub=value` assignments (typed by the fields); ConfigError for unknown keys or bad values."""
    for assignment in assignments:
        if "=" not in assignment:
            raise ConfigError(f"override {assignment!r} must look like key=value")
        key, text = assignment.split("=", 1)
        config = _set(config, key.strip().split("."), text.strip(), key.strip())
    return config


def to_dict(config) -> dict:
    """The config as plain JSON-ready data."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _build(cls, data: dict, where: str):
    types_ = _field_types(cls)
    unknown = set(data) - set(types_)
    if unknown:
        raise ConfigError(f"unknown config key '{where}{sorted(unknown)[0]}'; {cls.__name__} has {', '.join(types_)}")
    kwargs = {}
    for name, value in data.items():
        kind = types_[name]
        if is_dataclass(kind):
            kwargs[name] = _build(kind, value, f"{where}{name}.")
        elif typing.get_origin(kind) in (tuple, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    return cls(**kwargs)


def from_dict(data: dict) -> RunConfig:
    """A RunConfig from `to_dict` output (strict: unknown keys are errors)."""
    return _build(RunConfig, data, "")
