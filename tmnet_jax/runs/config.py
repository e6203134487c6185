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
import math
import types
import typing
from dataclasses import dataclass, field, fields, is_dataclass, replace
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tmnet_jax.data.image_condition import IMAGE_FEATURES, ImageConditionConfig
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.pixelsnail import PixelSNAILConfig, preset_config
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.runs.priors import OTHERS_PRIORS, TEXTURE_VAES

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
    eval_every: every this many steps (a multiple of log_every; 0: never) the stage's held-out loss on the
        test split is logged as held_out_loss.
    patience: with eval_every, stop after this many evaluations without a better held-out loss (0: train all
        steps); either way the stage ends with the parameters of its best evaluation.
    """

    batch_size: int = 8
    steps: int = 1000
    seed: int = 0
    log_every: int = 10
    checkpoint_every: int = 200
    keep_checkpoints: int = 3
    eval_every: int = 0
    patience: int = 0

    def __post_init__(self):
        if self.eval_every and self.eval_every % self.log_every:
            raise ConfigError(f"eval_every ({self.eval_every}) must be a multiple of log_every ({self.log_every})")
        if self.patience and not self.eval_every:
            raise ConfigError("patience needs eval_every: early stopping watches the held-out loss")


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
    prior_geometry: the priors' geometry condition ("part_latent", "descriptor", or "latent": the authors').
    prior_condition_order: "geometry_first" ([geometry, seed texture], training and sampling) or "texture_first"
        (the order the authors trained with, for their imported priors).
    The ablations of the paper (docs/training.md#ablation-switches):
    seed_part: the part sampled first, whose texture conditions the others ("" = the category's
        first part); others_priors: "shared" (one prior for every other part) or "per_part" (one per
        part, the authors'); seed_texture_condition: False conditions the other parts on their
        geometry alone (Fig 21); texture_vaes: "shared" (one TextureVAE for every part) or "per_part"
        (one per part, the paper's Algorithm 1; needs others_priors "per_part": each part's index maps
        are in its own codebook).
    image_condition: image-guided top priors and their guide renders (off by default; docs/image-guided.md).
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
    prior_condition_order: str = "geometry_first"
    seed_part: str = ""
    others_priors: str = "shared"
    seed_texture_condition: bool = True
    texture_vaes: str = "shared"
    image_condition: ImageConditionConfig = field(default_factory=ImageConditionConfig)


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
    """ConfigError when a data set's category or texture channels (or, with `patches`, its patch size l) differ
    from the config's. Every stage checks the channels, so a mismatch stops a run before anything trains."""
    if patches and dataset.l != config.l:
        raise ConfigError(
            f"{dataset.root}: patches are {dataset.l} px but the config says l = {config.l} (set l={dataset.l})"
        )
    if dataset.category != config.category:
        raise ConfigError(
            f"{dataset.root}: a {dataset.category} data set but the config's category is {config.category}"
        )
    if dataset.channels != config.texture_vae.channels:
        kinds = {3: "RGB", 4: "RGBA"}
        raise ConfigError(
            f"{dataset.root}: {kinds[dataset.channels]} textures ({dataset.channels} channels) but the config's "
            f"texture_vae.channels is {config.texture_vae.channels} (set texture_vae.channels={dataset.channels})"
        )


# -- validation ---------------------------------------------------------------------------------------
_SEED_MAX = 2**32 - 1
_POSITIVE = ("at least 1", lambda v: v >= 1)
_NON_NEGATIVE = ("at least 0", lambda v: v >= 0)
_POSITIVE_REAL = ("greater than 0", lambda v: v > 0)
_SEED = (f"from 0 to {_SEED_MAX}", lambda v: 0 <= v <= _SEED_MAX)
_SIZES = ("a non-empty list of sizes of at least 1", lambda v: len(v) > 0 and min(v) >= 1)


def _one_of(*choices):
    return (f"one of {', '.join(map(str, choices))}", lambda v: v in choices)


def _between(low, high, open_high=False):
    return (
        f"from {low} to {high}" + (" (exclusive)" if open_high else ""),
        lambda v: low <= v < high if open_high else low <= v <= high,
    )


# Valid values of each field, by the dataclass that holds it (PixelSNAILConfig checks its own in
# __post_init__). docs/training.md lists them.
RULES: dict[type, dict[str, tuple[str, Any]]] = {
    RunConfig: {
        "name": ("a non-empty name", lambda v: len(v.strip()) > 0),
        "category": _one_of("chair", "table", "car", "plane"),
        "l": _between(8, 2048),
        "prior_geometry": _one_of("part_latent", "descriptor", "latent"),
        "prior_condition_order": _one_of("geometry_first", "texture_first"),
        "others_priors": _one_of(*OTHERS_PRIORS),
        "texture_vaes": _one_of(*TEXTURE_VAES),
    },
    StageConfig: {
        "batch_size": _POSITIVE,
        "steps": _POSITIVE,
        "seed": _SEED,
        "log_every": _POSITIVE,
        "checkpoint_every": _POSITIVE,
        "keep_checkpoints": _POSITIVE,
        "eval_every": _NON_NEGATIVE,
        "patience": _NON_NEGATIVE,
    },
    OptimizerConfig: {
        "name": _one_of("adam", "adamw"),
        "learning_rate": _POSITIVE_REAL,
        "schedule": _one_of("constant", "cosine"),
        "warmup_steps": _NON_NEGATIVE,
        "clip_norm": _NON_NEGATIVE,
        "weight_decay": _NON_NEGATIVE,
    },
    PartVAEConfig: {
        "conv": _one_of("sdm", "graph"),
        "graph_self_weight": _POSITIVE_REAL,
        "activation": _one_of("tanh", "relu"),
        "channels": _SIZES,
        "latent": _POSITIVE,
        "recon_weight": _NON_NEGATIVE,
        "kl_weight": _NON_NEGATIVE,
        "kl_anneal_steps": _NON_NEGATIVE,
    },
    SPVAEConfig: {
        "hidden": _SIZES,
        "latent": _POSITIVE,
        "negative_slope": _NON_NEGATIVE,
        "kl_weight": _NON_NEGATIVE,
        "kl_anneal_steps": _NON_NEGATIVE,
        "binary_weight": _NON_NEGATIVE,
        "continuous_weight": _NON_NEGATIVE,
        "latent_weight": _NON_NEGATIVE,
        "mu_activation": _one_of("none", "sigmoid"),
        "output_activation": _one_of("none", "tanh"),
    },
    TextureVAEConfig: {
        "layout": _one_of("patches", "atlas"),
        "channels": _one_of(3, 4),
        "hidden": _SIZES,
        "top_downsamples": _POSITIVE,
        "res_channels": _POSITIVE,
        "res_blocks": _NON_NEGATIVE,
        "n_codes": _between(2, 32767),  # index maps are stored as int16
        "code_dim": _POSITIVE,
        "decay": _between(0.0, 1.0, open_high=True),
        "eps": _POSITIVE_REAL,
        "beta": _NON_NEGATIVE,
        "seam_weight": _NON_NEGATIVE,
        "hole_weight": _NON_NEGATIVE,
        "dead_threshold": _NON_NEGATIVE,
        "dead_fraction": _between(0.0, 1.0),
    },
    ImageConditionConfig: {
        "views": _POSITIVE,
        "blank_views": _NON_NEGATIVE,
        "size": _between(16, 1024),
        "crop": _between(8, 256),
        "elevation_deg": _between(-80.0, 80.0),
        "elevation_jitter_deg": _between(0.0, 80.0),
        "distance": _POSITIVE_REAL,
        "distance_jitter": _NON_NEGATIVE,
        "fov_deg": _between(5.0, 120.0),
        "seed": _SEED,
        "features": _one_of(*IMAGE_FEATURES),
        "encoder_channels": _SIZES,
        "feature_dim": _POSITIVE,
        "geometry_dropout": _between(0.0, 1.0),
    },
}


def _type_error(value, kind) -> str | None:
    """Why `value` is not of the annotated `kind` (None when it is)."""
    origin = typing.get_origin(kind)
    if origin in (tuple, list):
        if not isinstance(value, (tuple, list)):
            return f"expected a list, got {value!r}"
        (item,) = typing.get_args(kind)[:1] or (str,)
        return next((why for why in (_type_error(v, item) for v in value) if why), None)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(kind)
        return None if any(_type_error(value, a) is None for a in args) else f"expected {kind}, got {value!r}"
    if kind is type(None):
        return None if value is None else "expected None"
    if kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        return None if ok else f"expected a finite number, got {value!r}"
    if kind is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else f"expected an integer, got {value!r}"
    if kind in (bool, str):
        return None if isinstance(value, kind) else f"expected {kind.__name__}, got {value!r}"
    return None


def _check(obj, where: str) -> None:
    rules = RULES.get(type(obj), {})
    for name, kind in _field_types(type(obj)).items():
        value, key = getattr(obj, name), f"{where}{name}"
        if is_dataclass(kind):
            _check(value, f"{key}.")
            continue
        why = _type_error(value, kind)
        if why is None and name in rules and not rules[name][1](value):
            why = f"must be {rules[name][0]}, got {value!r}"
        if why is not None:
            raise ConfigError(f"{key}: {why}")


def validate(config: RunConfig) -> RunConfig:
    """`config` itself when every field has its type and lies in its range (`RULES`) and the patch size suits
    the TextureVAE; ConfigError naming the first bad field otherwise."""
    if not isinstance(config, RunConfig):
        raise ConfigError(f"expected a RunConfig, got {type(config).__name__}")
    _check(config, "")
    parts = get_category(config.category).parts
    if config.seed_part and config.seed_part not in parts:
        raise ConfigError(f"seed_part: {config.seed_part!r} is not a {config.category} part ({', '.join(parts)})")
    if config.texture_vaes == "per_part" and config.others_priors != "per_part":
        raise ConfigError(
            'texture_vaes: "per_part" needs others_priors "per_part" (each part\'s index maps use its own '
            "codebook, so one prior cannot draw several parts)"
        )
    image = config.image_condition
    if image.enabled and config.prior_top.cond_kind == "quantized_vector":
        raise ConfigError("image_condition.enabled: the image-guided priors need prior_top.cond_kind 'vector'")
    if image.enabled and image.distance <= image.distance_jitter:
        raise ConfigError(
            f"image_condition.distance_jitter: {image.distance_jitter} would put cameras at the shape's centre "
            f"(distance {image.distance})"
        )
    tex = config.texture_vae
    bottom, top = tex.grid(config.l)
    above = tex.top_downsamples * (len(tex.levels) - 1)
    if bottom * 2 ** len(tex.hidden) != config.l or top < 1 or bottom % 2**above:
        raise ConfigError(
            f"l: {config.l} px patches do not divide into the TextureVAE's grids ({len(tex.hidden)} downsamplings to "
            f"the bottom map, {above} more to the top): use a multiple of {2 ** (len(tex.hidden) + above)}"
        )
    return config


def load_config(name_or_path: str | Path) -> RunConfig:
    """Run a config file's `get_config()`: a packaged name (`tiny`, `chair`, `table`, `car`, `plane`) or a
    file path; ConfigError naming the file when it is missing or wrong."""
    path = config_source(name_or_path)
    if path.suffix != ".py" or not path.is_file():
        raise ConfigError(f"{path}: not a config file (a Python file defining get_config())")
    spec = importlib.util.spec_from_file_location(f"tmnet_config_{path.stem}", path)
    assert spec is not None and spec.loader is not None  # a .py file always has a source loader
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # a config file is Python: report what went wrong in it
        raise ConfigError(f"{path}: cannot load ({type(exc).__name__}: {exc})") from None
    if not hasattr(module, "get_config"):
        raise ConfigError(f"{path}: defines no get_config()")
    try:
        config = module.get_config()
    except Exception as exc:  # the config's own code failed (e.g. a PixelSNAILConfig it builds is invalid)
        raise ConfigError(f"{path}: get_config() failed ({type(exc).__name__}: {exc})") from None
    if not isinstance(config, RunConfig):
        raise ConfigError(f"{path}: get_config() must return a RunConfig, got {type(config).__name__}")
    try:
        return validate(config)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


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
        try:
            return replace(obj, **{name: _parse(text, types_[name], full_key)})
        except (TypeError, ValueError) as exc:  # a config class that checks itself (PixelSNAILConfig)
            if isinstance(exc, ConfigError):
                raise
            raise ConfigError(f"{full_key}={text}: {exc}") from None
    child = getattr(obj, name)
    if not is_dataclass(child):
        raise ConfigError(f"unknown config key {full_key!r}: {name} has no fields")
    return replace(obj, **{name: _set(child, path[1:], text, full_key)})


def override(config: RunConfig, assignments: list[str]) -> RunConfig:
    """Apply `key.sub=value` assignments (typed by the fields) and `validate` the result; ConfigError for unknown
    keys or bad values, before anything is written."""
    for assignment in assignments:
        if "=" not in assignment:
            raise ConfigError(f"override {assignment!r} must look like key=value")
        key, text = assignment.split("=", 1)
        config = _set(config, key.strip().split("."), text.strip(), key.strip())
    try:
        return validate(config)
    except ConfigError as exc:
        raise ConfigError(f"{exc} (after --set {' '.join(assignments)})" if assignments else str(exc)) from None


def to_dict(config) -> dict:
    """The config as plain JSON-ready data."""
    return json.loads(json.dumps(dataclasses.asdict(config)))


def _build(cls, data: dict, where: str):
    types_ = _field_types(cls)
    unknown = set(data) - set(types_)
    if unknown:
        raise ConfigError(f"unknown config key {where + sorted(unknown)[0]!r}; {cls.__name__} has {', '.join(types_)}")
    kwargs = {}
    for name, value in data.items():
        kind = types_[name]
        if is_dataclass(kind):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}{name}: expected a group of fields, got {value!r}")
            kwargs[name] = _build(kind, value, f"{where}{name}.")
        elif typing.get_origin(kind) in (tuple, list) and isinstance(value, list):
            kwargs[name] = tuple(value)
        else:
            kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where.rstrip('.') or cls.__name__}: {exc}") from None


def from_dict(data: dict) -> RunConfig:
    """A validated RunConfig from `to_dict` output (strict: unknown keys and bad values are errors)."""
    if not isinstance(data, dict):
        raise ConfigError(f"expected a config object, got {type(data).__name__}")
    return validate(_build(RunConfig, data, ""))
