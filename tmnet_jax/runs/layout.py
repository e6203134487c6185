"""The on-disk layout of a run folder (RUN): the one place that knows its names.

    RUN/dataset.json               the data set the run trains on (root, category, l, shapes, fingerprint)
    RUN/.tmnet.lock                held while a process trains in RUN (`tmnet_jax.fileio.FolderLock`)
    RUN/<stage>/config.json        the resolved RunConfig the stage was trained with
    RUN/<stage>/checkpoints/<step>/ orbax checkpoints (model, train, loader items)
    RUN/<stage>/metrics.jsonl      logged metrics; RUN/<stage>/tensorboard/ the same as event files
    RUN/<stage>/eval.json          the stage's held-out evaluation
    RUN/<stage>/import.json        a stage imported from a reference checkpoint (source file, sha256)
    RUN/part_vae/<group>/          one PartVAE stage per part group
    RUN/part_vae/groups.json       group -> parts, the trained and the skipped groups
    RUN/part_vae/normalizer.json   the data set's ACAP feature ranges
    RUN/part_vae/latents.npz       shape name -> (n, d) part latents (the SP-VAE's input)
    RUN/texture_vae/<part>/, parts.json   one TextureVAE per part: a stage per part, and which had data
    RUN/encoded/index.json, <shape>.npz   TextureVAE index maps (`tmnet_jax.runs.encoded`)
    RUN/image_condition/<shape>.npz, index.json   guide renders of image-guided runs
                                   (`tmnet_jax.data.image_condition`)
    RUN/provenance.json            where the run came from, when recorded (`tmnet info` shows it)
    RUN/export.json                an exported run (`tmnet_jax.runs.export`: model items only, for inference)

Stages: part_vae/<group>, sp_vae, texture_vae (texture_vae/<part> with one per part),
pixelsnail_{top,bottom}_{seed,others} (with per-part priors: pixelsnail_{top,bottom}_<part> for every part but
the seed).
docs/runs.md describes every file. A folder is a run folder once it holds dataset.json, part_vae/groups.json or a
stage's config.json (`is_run_folder`).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json, atomic_write_npz, read_json, read_npz
from tmnet_jax.geometry.acap import FeatureNormalizer
from tmnet_jax.resume import ResumeMismatchError, differences, fingerprint
from tmnet_jax.runs.config import ConfigError, RunConfig, from_dict, to_dict

PART_VAE = "part_vae"
SP_VAE = "sp_vae"
TEXTURE_VAE = "texture_vae"
ENCODED = "encoded"
IMAGE_CONDITION = "image_condition"
DATASET_RECORD = "dataset.json"
PROVENANCE = "provenance.json"
EXPORT_RECORD = "export.json"
PRIOR_LEVELS = ("top", "middle", "bottom")  # "middle": runs over whole atlases (texture_vae.layout = "atlas")
PRIOR_PARTS = ("seed", "others")  # the prior keys of a run with shared priors (`tmnet_jax.runs.priors.PriorPlan`)

# Fields that may change between a stage and its resumption (train longer, log differently).
_RESUMABLE_FIELDS = {"steps", "log_every", "checkpoint_every", "keep_checkpoints"}
# Fields that only the priors read: the other stages of an ablation's runs (another seed part, no seed-texture
# condition, per-part priors) are the same stages, and may be shared by copying them (and the seed part's priors
# too, when only the other parts' priors differ)
_PRIOR_ONLY_FIELDS = {
    "seed_part",
    "others_priors",
    "seed_texture_condition",
    "prior_condition_order",
    "image_condition",
}
# Fields the geometry stages (PartVAEs, SP-VAE) do not read: runs that differ only in their TextureVAE or priors
# (one TextureVAE per part, another codebook setting) share them
_TEXTURE_FIELDS = {
    "texture_vaes",
    "texture_vae",
    "texture_train",
    "texture_optimizer",
    "prior_top",
    "prior_bottom",
    "prior_top_train",
    "prior_bottom_train",
    "prior_optimizer",
}


def group_stage(group: str) -> str:
    """part_vae/<group>: the stage folder of one part group's PartVAE."""
    return f"{PART_VAE}/{group}"


def texture_vae_stage(part: str | None = None) -> str:
    """texture_vae (one TextureVAE for every part), or texture_vae/<part> (one per part)."""
    return TEXTURE_VAE if part is None else f"{TEXTURE_VAE}/{part}"


def prior_stage(level: str, part: str) -> str:
    """pixelsnail_<level>_<part>, e.g. pixelsnail_top_seed; part is a prior key of `tmnet_jax.runs.priors`
    ("seed", "others", or a part name for per-part priors)."""
    if level not in PRIOR_LEVELS or not re.fullmatch(r"[a-z][a-z0-9_]*", part or ""):
        raise TmnetError(
            f"prior level must be one of {', '.join(PRIOR_LEVELS)} and part {', '.join(PRIOR_PARTS)} or a part name, "
            f"got {level!r}, {part!r}"
        )
    return f"pixelsnail_{level}_{part}"


def is_run_folder(path: str | Path) -> bool:
    """Whether `path` is a run folder: it holds dataset.json, part_vae/groups.json or a stage's config.json."""
    return RunLayout(path).is_run()


def runs_inside(path: str | Path) -> list[Path]:
    """The run folders directly inside `path` (the OUT of `tmnet demo` holds OUT/run), by name; [] when `path` is
    not a readable folder."""
    root = Path(path)
    try:
        children = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError:
        return []
    return [child for child in children if is_run_folder(child)]


def dataset_record(dataset) -> dict[str, Any]:
    """What RUN/dataset.json records of a data set: where it was, and a fingerprint of what training reads from
    its manifest (category, l, splits, feature ranges)."""
    m = dataset.manifest
    identity = {"category": m["category"], "l": m["l"], "splits": m["splits"], "ranges": m["ranges"]}
    return {
        "root": str(Path(dataset.root).resolve()),
        "category": m["category"],
        "l": m["l"],
        "train": len(m["splits"]["train"]),
        "test": len(m["splits"]["test"]),
        "fingerprint": fingerprint(identity),
    }


class RunLayout:
    """Paths and small files of one run folder (root: RUN)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunLayout({str(self.root)!r})"

    # -- per stage --------------------------------------------------------------------------------
    def stage_dir(self, stage: str) -> Path:
        return self.root / stage

    def config_path(self, stage: str) -> Path:
        return self.root / stage / "config.json"

    def checkpoints_dir(self, stage: str) -> Path:
        return self.root / stage / "checkpoints"

    def metrics_path(self, stage: str) -> Path:
        return self.root / stage / "metrics.jsonl"

    def eval_path(self, stage: str) -> Path:
        return self.root / stage / "eval.json"

    def import_path(self, stage: str) -> Path:
        """RUN/<stage>/import.json: written by `tmnet import-checkpoint` (the stage holds converted weights)."""
        return self.root / stage / "import.json"

    def has_stage(self, stage: str) -> bool:
        """True once a stage has been started (its config.json exists)."""
        return self.config_path(stage).exists()

    def stages_on_disk(self) -> list[str]:
        """Every stage of RUN that has been started (holds its config.json), by name."""
        folders = [self.root / SP_VAE, self.root / TEXTURE_VAE, *self.root.glob(f"{TEXTURE_VAE}/*")]
        folders += [*self.root.glob(f"{PART_VAE}/*"), *self.root.glob("pixelsnail_*")]
        return sorted(p.relative_to(self.root).as_posix() for p in folders if (p / "config.json").is_file())

    def is_run(self) -> bool:
        """Whether RUN is a run folder: it holds dataset.json, part_vae/groups.json or a stage's config.json."""
        return self.dataset_path.is_file() or self.groups_path.is_file() or bool(self.stages_on_disk())

    def not_a_run(self) -> str | None:
        """The error line "RUN: not a run folder; did you mean RUN/run?" when RUN is not a run folder but a folder
        in it is one (the OUT of `tmnet demo`); None otherwise."""
        if self.is_run():
            return None
        inside = runs_inside(self.root)
        if not inside:
            return None
        return f"{self.root}: not a run folder; did you mean {' or '.join(str(p) for p in inside)}?"

    def _read_json(self, path: Path, missing: str, error: type[Exception] = TmnetError) -> Any:
        """`read_json` of a file of RUN; when the file is missing and RUN is not a run folder but holds one, the
        error is `not_a_run`'s line instead."""
        if not path.exists():
            hint = self.not_a_run()
            if hint:
                raise error(hint)
        return read_json(path, missing, error)

    def _read_record(self, path: Path, what: str) -> dict[str, Any] | None:
        """A file of RUN holding a JSON object, None when it is absent; TmnetError naming it when it holds another
        value (`what` says what it should be)."""
        if not path.exists():
            return None
        record = read_json(path, "missing")
        if not isinstance(record, dict):
            raise TmnetError(f"{path}: not {what} (a JSON object expected)")
        return record

    def read_stage_config(self, stage: str, hint: str = "train this stage first") -> RunConfig:
        """The resolved RunConfig of RUN/<stage>/config.json; ConfigError naming the file when missing."""
        return from_dict(self._read_json(self.config_path(stage), f"missing; {hint}", ConfigError))

    def write_stage_config(self, stage: str, config: RunConfig) -> None:
        """Write RUN/<stage>/config.json; ConfigError when an existing one differs in more than run length / logging."""
        path = self.config_path(stage)
        new = to_dict(config)
        if path.exists():
            old = json.loads(path.read_text())
            ignore = _RESUMABLE_FIELDS | (set() if stage.startswith("pixelsnail_") else _PRIOR_ONLY_FIELDS)
            if stage.startswith((PART_VAE, SP_VAE)):
                ignore |= _TEXTURE_FIELDS
            if stage.startswith("pixelsnail_") and stage.endswith("_seed"):
                ignore |= _PRIOR_ONLY_FIELDS - {"seed_part", "image_condition"}  # they do not see the others
            if stage.startswith(("pixelsnail_bottom_", "pixelsnail_middle_")):
                ignore |= {"image_condition"}  # the levels below the top are conditioned on maps alone
            changed = differences(old, new, ignore=frozenset(ignore))
            if changed:
                raise ConfigError(
                    f"{path}: this stage was started with a different config ({'; '.join(changed[:4])}); "
                    "use the same config to resume, or a new --workdir"
                )
        atomic_write_json(path, new)

    @property
    def dataset_path(self) -> Path:
        return self.root / DATASET_RECORD

    def read_dataset_record(self) -> dict[str, Any] | None:
        """RUN/dataset.json (see `dataset_record`; "previous" when the run went on with another data set), None
        when the run has not recorded one."""
        return self._read_record(self.dataset_path, "a data set record")

    def bind_dataset(self, dataset, allow_other: bool = False) -> None:
        """Record the data set in RUN/dataset.json on a run's first stage; later stages must use the same one
        (same fingerprint; it may have moved): ResumeMismatchError naming both otherwise, unless `allow_other`,
        which records the new one (and the previous in "previous")."""
        new = dataset_record(dataset)
        old = read_json(self.dataset_path, "missing") if self.dataset_path.exists() else None
        if isinstance(old, dict) and old.get("fingerprint") == new["fingerprint"]:
            return
        if isinstance(old, dict) and not allow_other:
            changed = differences(
                {k: old.get(k) for k in ("category", "l", "train", "test")},
                {k: new[k] for k in ("category", "l", "train", "test")},
            )
            raise ResumeMismatchError(
                f"{self.root}: trained on the data set {old.get('root')} but --data is {new['root']}, another data set "
                f"({'; '.join(changed) or 'other shapes or feature ranges'}); use the same data set, a new --workdir, "
                "or --allow-other-data to go on with this one"
            )
        atomic_write_json(self.dataset_path, new | ({"previous": old} if isinstance(old, dict) else {}))

    def read_eval(self, stage: str) -> dict[str, Any] | None:
        """RUN/<stage>/eval.json, None when the stage has none; TmnetError naming the file when it is not a JSON
        object."""
        return self._read_record(self.eval_path(stage), "an evaluation report")

    @property
    def provenance_path(self) -> Path:
        return self.root / PROVENANCE

    @property
    def export_path(self) -> Path:
        """RUN/export.json: written by `tmnet_jax.runs.export` (every stage holds model items only)."""
        return self.root / EXPORT_RECORD

    def read_provenance(self) -> dict[str, Any] | None:
        """RUN/provenance.json, None when the run has none."""
        return self._read_record(self.provenance_path, "a provenance record")

    def write_eval(self, stage: str, report: dict) -> Path:
        """RUN/<stage>/eval.json."""
        path = self.eval_path(stage)
        atomic_write_json(path, report)
        return path

    # -- the PartVAE stage's shared files ---------------------------------------------------------
    @property
    def groups_path(self) -> Path:
        return self.root / PART_VAE / "groups.json"

    @property
    def normalizer_path(self) -> Path:
        return self.root / PART_VAE / "normalizer.json"

    @property
    def latents_path(self) -> Path:
        return self.root / PART_VAE / "latents.npz"

    def read_groups(self) -> dict[str, Any]:
        """RUN/part_vae/groups.json: {"share", "groups": {group: [parts]}, "trained", "skipped"}."""
        return self._read_json(self.groups_path, "missing; train the PartVAEs first (tmnet train part-vae)")

    def write_groups(self, share: bool, groups: dict[str, list[str]], trained: list[str]) -> None:
        atomic_write_json(
            self.groups_path,
            {"share": share, "groups": groups, "trained": trained, "skipped": [g for g in groups if g not in trained]},
        )

    def read_normalizer(self) -> FeatureNormalizer:
        return FeatureNormalizer.from_dict(self._read_json(self.normalizer_path, "missing; train the PartVAEs first"))

    def write_normalizer(self, normalizer: FeatureNormalizer) -> None:
        atomic_write_json(self.normalizer_path, normalizer.to_dict())

    def read_part_latents(self) -> dict[str, np.ndarray]:
        """shape name -> (n, d) part latents of RUN/part_vae/latents.npz."""
        if not self.latents_path.exists():
            raise TmnetError(
                self.not_a_run() or f"{self.latents_path}: missing; train the PartVAEs first (tmnet train part-vae)"
            )
        return read_npz(self.latents_path)

    def write_part_latents(self, latents: dict[str, np.ndarray]) -> Path:
        atomic_write_npz(self.latents_path, **latents)
        return self.latents_path

    # -- one TextureVAE per part ---------------------------------------------------------------------
    @property
    def texture_parts_path(self) -> Path:
        return self.root / TEXTURE_VAE / "parts.json"

    def read_texture_parts(self) -> dict[str, Any]:
        """RUN/texture_vae/parts.json: {"trained": [parts with their own TextureVAE], "skipped": {part: why}}."""
        return self._read_json(
            self.texture_parts_path, "missing; train the TextureVAEs first (tmnet train texture-vae)"
        )

    def write_texture_parts(self, trained: list[str], skipped: dict[str, str]) -> None:
        atomic_write_json(self.texture_parts_path, {"trained": trained, "skipped": skipped})

    # -- encoded index maps ------------------------------------------------------------------------
    @property
    def encoded_dir(self) -> Path:
        return self.root / ENCODED

    @property
    def image_condition_dir(self) -> Path:
        return self.root / IMAGE_CONDITION
