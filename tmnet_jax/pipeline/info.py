"""`tmnet info PATH`: what a folder is and what is in it.

`describe(path)` returns a plain dict (JSON-ready) whose "kind" is one of

- "run": a run folder (`tmnet_jax.runs.layout`): its data set, seed part, whether the top priors are image-guided,
  each stage with its newest checkpoint step, its configured steps and its held-out numbers (eval.json), and
  RUN/provenance.json when the run has one;
- "dataset": a prepared data set (`tmnet_jax.data.dataset`): category, l, shapes, splits;
- "raw": raw shapes (what `tmnet data synth` and the importers write: a folder per shape, one mesh per part);
- "results": the OUT of `tmnet generate`, `texture` or `interpolate` (`tmnet_jax.pipeline.results`);
- "demo": the OUT of `tmnet demo`, each thing in it described in one line.

`tmnet_jax.pipeline.info_text.info_lines(info)` formats it as text. A folder that is none of these is a
TmnetError naming it, with the folder in it that is one when there is such a folder ("not a run folder; did you
mean OUT/run?").
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tmnet_jax.data.dataset import MANIFEST, Dataset
from tmnet_jax.data.raw import MESH_SUFFIXES
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import read_json
from tmnet_jax.geometry.categories import CATEGORIES, part_groups
from tmnet_jax.pipeline.results import SUMMARY
from tmnet_jax.pipeline.viewer import VIEWER_DIR
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.config import RunConfig, StageConfig
from tmnet_jax.runs.layout import (
    PART_VAE,
    SP_VAE,
    TEXTURE_VAE,
    RunLayout,
    group_stage,
    is_run_folder,
    prior_stage,
    texture_vae_stage,
)
from tmnet_jax.runs.priors import SEED, PriorPlan

KINDS = ("run", "dataset", "raw", "results", "demo")
STRUCTURE = "structure.json"  # in every result folder (`tmnet_jax.pipeline.results`)
GALLERY = "index.html"
# the run and the data set of a demo's OUT, and what it writes beside its folders (`tmnet_jax.pipeline.demo`)
DEMO_RUN = "run"
DEMO_DATASET = "dataset"
DEMO_FILES = {
    SUMMARY: "the demo's summary: settings, timings, headline numbers",
    "eval.json": "the run's evaluation (as `tmnet eval` writes it)",
    GALLERY: "the gallery of every result",
    "guide.png": "the guide image of the image-guided texturing",
}


def describe(path: str | Path) -> dict[str, Any]:
    """What the folder `path` is and what is in it (see the module docstring); TmnetError with one line naming it
    when it is missing, a file, or none of the kinds."""
    root = Path(path)
    if not root.exists():
        raise TmnetError(f"{root}: no such folder")
    if not root.is_dir():
        raise TmnetError(f"{root}: a file, not a folder (give a run, data set, raw shapes, results or demo folder)")
    info = _describe(root)
    if info is None:
        raise TmnetError(_unknown(root))
    return info


def kind_of(root: str | Path) -> str | None:
    """Which of KINDS a folder is, None when none, from what it holds (no file but a summary.json is read). A demo
    is tested first: it holds a summary.json like results."""
    root = Path(root)
    has_run = is_run_folder(root / DEMO_RUN) or _is_demo_summary(_results_summary(root))
    if has_run and (root / DEMO_DATASET / MANIFEST).is_file():
        return "demo"
    if is_run_folder(root):
        return "run"
    if (root / MANIFEST).is_file():
        return "dataset"
    if _result_folders(root) or _results_summary(root) is not None:
        return "results"
    if _raw_shape_folders(root):
        return "raw"
    return None


def _is_demo_summary(summary: dict[str, Any] | None) -> bool:
    """Whether a summary.json is the demo's (the demo on a shipped run keeps no run folder in its OUT)."""
    return isinstance(summary, dict) and {"out", "gallery", "workdir"} <= set(summary)


def _describe(root: Path) -> dict[str, Any] | None:
    """The description of a folder of one of the kinds, None otherwise."""
    kind = kind_of(root)
    describers = {
        "demo": describe_demo,
        "run": describe_run,
        "dataset": describe_dataset,
        "results": describe_results,
        "raw": describe_raw,
    }
    return describers[kind](root) if kind else None


def _unknown(root: Path) -> str:
    """The error line of a folder that is none of the kinds, with a hint when a folder in it (or the one above it)
    is one."""
    hint = RunLayout(root).not_a_run()
    if hint:
        return hint
    what = "not a run, data set, raw shapes, results or demo folder"
    for other in [*(p for p in _children(root) if p.is_dir()), root.parent]:
        if other != root and _quietly(kind_of, other) is not None:
            return f"{root}: {what}; did you mean {other}?"
    return f"{root}: {what}"


def _quietly(function, root: Path):
    """function(root), None for a damaged or unreadable folder."""
    try:
        return function(root)
    except (TmnetError, OSError):
        return None


def _children(root: Path) -> list[Path]:
    """The entries of a folder but hidden ones (.tmnet.lock), by name."""
    return sorted(p for p in root.iterdir() if not p.name.startswith("."))


# -- runs ----------------------------------------------------------------------------------------
def stage_train_config(config: RunConfig, stage: str) -> StageConfig:
    """The StageConfig (steps, batch size, ...) a stage of the run trains with."""
    if stage.startswith(PART_VAE):
        return config.part_vae_train
    if stage == SP_VAE:
        return config.sp_vae_train
    if stage.startswith(TEXTURE_VAE):
        return config.texture_train
    return config.prior_top_train if stage.startswith("pixelsnail_top_") else config.prior_bottom_train


def _run_config(layout: RunLayout) -> RunConfig | None:
    """The config the run's plan is read from: the top seed prior's (the priors' fields are its), else the first
    stage's that exists; None when no stage has been started."""
    started = layout.stages_on_disk()
    if not started:
        return None
    seed_prior = prior_stage("top", SEED)
    return layout.read_stage_config(seed_prior if seed_prior in started else started[0])


def _planned_stages(layout: RunLayout, config: RunConfig) -> list[tuple[str, str | None]]:
    """(stage, why it is skipped or None) of every stage of the run's plan in training order, then any other
    stage found in RUN."""
    if layout.groups_path.exists():
        groups = layout.read_groups()
        skipped = {g: "no training data" for g in groups.get("skipped", [])}
        planned = [(group_stage(g), skipped.get(g)) for g in groups["groups"]]
    else:
        planned = [(group_stage(g), None) for g in part_groups(config.category, config.part_vae_share)]
    planned.append((SP_VAE, None))
    planned.append((texture_vae_stage(), None))
    if config.texture_vaes == "per_part":
        parts = CATEGORIES[config.category].parts
        skipped = layout.read_texture_parts().get("skipped", {}) if layout.texture_parts_path.exists() else {}
        planned += [(texture_vae_stage(p), skipped.get(p)) for p in parts]
    planned += [(prior_stage(level, key), None) for level, key in PriorPlan.of(config).order()]
    names = {stage for stage, _ in planned}
    return planned + [(stage, None) for stage in layout.stages_on_disk() if stage not in names]


def _latest_step(layout: RunLayout, stage: str) -> int | None:
    """The newest complete checkpoint of a stage, None when it has none."""
    if not layout.checkpoints_dir(stage).is_dir():
        return None
    checkpoints = Checkpoints(layout.checkpoints_dir(stage), read_only=True)
    try:
        return checkpoints.latest_step()
    finally:
        checkpoints.close()


def eval_numbers(report: dict[str, Any]) -> dict[str, int | float]:
    """The numbers of an eval.json: its top-level ones and those of its objects one level down
    ("codes.exists_accuracy"); lists, deeper objects, text and the evaluated checkpoint step left out."""
    out: dict[str, int | float] = {}
    for key, value in report.items():
        if key == "checkpoint_step":
            continue
        if is_number(value):
            out[key] = value
        elif isinstance(value, dict):
            out |= {f"{key}.{k}": v for k, v in value.items() if is_number(v)}
    return out


def _stage_eval(layout: RunLayout, stage: str) -> dict[str, Any] | None:
    """A stage's held-out report: RUN/<stage>/eval.json, for a PartVAE group its entry of RUN/part_vae/eval.json."""
    if stage.startswith(f"{PART_VAE}/"):
        report = layout.read_eval(PART_VAE)
        group = stage.split("/", 1)[1]
        groups = report.get("groups") if report else None
        return groups.get(group) if isinstance(groups, dict) and isinstance(groups.get(group), dict) else None
    return layout.read_eval(stage)


def describe_stage(layout: RunLayout, stage: str, skipped: str | None = None) -> dict[str, Any]:
    """One stage of a run: whether it was started, its newest checkpoint step, the steps its config.json asks for,
    its held-out numbers (and the step they were measured at), and the reference it was imported from."""
    out: dict[str, Any] = {"stage": stage, "started": layout.has_stage(stage)}
    if skipped:
        out["skipped"] = skipped
    if out["started"]:
        config = layout.read_stage_config(stage)
        out["steps"] = stage_train_config(config, stage).steps
        out["checkpoint_step"] = _latest_step(layout, stage)
    report = _stage_eval(layout, stage)
    if report is not None:
        out["eval"] = eval_numbers(report)
        if is_number(report.get("checkpoint_step")):
            out["eval_step"] = report["checkpoint_step"]
    if layout.import_path(stage).exists():
        record = read_json(layout.import_path(stage), "missing")
        out["imported"] = {k: record.get(k) for k in ("source", "kind", "weights")} if isinstance(record, dict) else {}
    return out


def describe_run(root: str | Path) -> dict[str, Any]:
    """A run folder: category, l, the data set it trains on (RUN/dataset.json, and whether that folder is still
    there), seed part, image-guided top priors, each stage (`describe_stage`), RUN/provenance.json."""
    layout = RunLayout(root)
    record = layout.read_dataset_record()
    config = _run_config(layout)
    info: dict[str, Any] = {
        "kind": "run",
        "path": str(root),
        "category": config.category if config else (record or {}).get("category"),
        "l": config.l if config else (record or {}).get("l"),
        "dataset": None,
        "seed_part": PriorPlan.of(config).seed_name if config else None,
        "image_guided": config.image_condition.enabled if config else None,
        "stages": [],
        "provenance": layout.read_provenance(),
    }
    if record is not None:
        keys = ("root", "category", "l", "train", "test", "fingerprint")
        info["dataset"] = {k: record.get(k) for k in keys} | {
            "found": isinstance(record.get("root"), str) and (Path(record["root"]) / MANIFEST).is_file()
        }
    if config is not None:
        info["stages"] = [describe_stage(layout, stage, why) for stage, why in _planned_stages(layout, config)]
        if config.texture_vaes == "per_part":
            # RUN/texture_vae/ then holds the kind of the run's TextureVAEs and their evaluation over every part
            for stage in info["stages"]:
                stage["per_part"] = stage["stage"] == TEXTURE_VAE
    return info


# -- data sets and raw shapes --------------------------------------------------------------------
def describe_dataset(root: str | Path) -> dict[str, Any]:
    """A prepared data set: category, l, texture channels, shapes, the size of each split, failed shapes."""
    dataset = Dataset.open(root)
    report = Path(root) / "report.json"
    failed = None
    if report.is_file():
        record = read_json(report, "missing")
        failed = len(record["failed"]) if isinstance(record, dict) and isinstance(record.get("failed"), list) else None
    return {
        "kind": "dataset",
        "path": str(root),
        "category": dataset.category,
        "l": dataset.l,
        "channels": dataset.channels,
        "shapes": len(dataset.shapes),
        "splits": {name: len(names) for name, names in dataset.manifest["splits"].items()},
        "failed": failed,
    }


def _part_meshes(folder: Path) -> set[str]:
    """The names of the mesh files in a folder that are a part of some category ("back", "leg_ver_1", ...)."""
    parts = {p for category in CATEGORIES.values() for p in category.parts}
    try:
        return {p.stem for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES and p.stem in parts}
    except OSError:
        return set()


def _raw_shape_folders(root: Path) -> list[Path]:
    """The folders in `root` that hold part meshes (raw shapes), by name."""
    return [p for p in _children(root) if p.is_dir() and _part_meshes(p)]


def _recorded_category(folder: Path) -> str | None:
    """The category a raw shape's shape.json (`tmnet data synth`) or labels.json (the importers) records."""
    for name in ("shape.json", "labels.json"):
        try:
            record = json.loads((folder / name).read_text())
        except (OSError, ValueError):
            continue
        if isinstance(record, dict) and record.get("category") in CATEGORIES:
            return record["category"]
    return None


def describe_raw(root: str | Path) -> dict[str, Any]:
    """Raw shapes: how many, their names, and the category: the one their shape.json / labels.json record, else
    the only category whose part list holds every part file's name (None when that is not one)."""
    shapes = _raw_shape_folders(Path(root))
    recorded = {_recorded_category(shape) for shape in shapes}
    if len(recorded) == 1 and None not in recorded:
        category = recorded.pop()
    else:
        names = set().union(*(_part_meshes(shape) for shape in shapes))
        fits = [name for name, cat in CATEGORIES.items() if names <= set(cat.parts)]
        category = fits[0] if len(fits) == 1 else None
    return {
        "kind": "raw",
        "path": str(root),
        "shapes": len(shapes),
        "category": category,
        "names": [shape.name for shape in shapes],
    }


# -- results and demos ---------------------------------------------------------------------------
def _result_folders(root: Path) -> list[Path]:
    """The result folders in `root` (each holds a structure.json), by name."""
    return [p for p in _children(root) if (p / STRUCTURE).is_file()]


def _results_summary(root: Path) -> dict[str, Any] | None:
    """OUT/summary.json of generate, texture or interpolate (it names the run, "workdir"), None otherwise."""
    path = root / SUMMARY
    if not path.is_file():
        return None
    summary = read_json(path, "missing")
    return summary if isinstance(summary, dict) and "workdir" in summary else None


def results_kind(summary: dict[str, Any] | None, folders: list[Path]) -> str | None:
    """What a results folder holds, from its summary.json's fields: "interpolation steps" (interpolate),
    "image-guided textures" / "textures" (texture, with and without a guide image), "generated textured shapes"
    (generate) or "generated shapes (geometry only)" (generate --geometry-only); None without a summary."""
    if summary is None:
        return None
    if "a" in summary and "b" in summary:
        return "interpolation steps"
    if "shape" in summary:
        return "image-guided textures" if "guide" in summary else "textures"
    textured = any((folder / "shape.glb").is_file() for folder in folders)
    return "generated textured shapes" if textured else "generated shapes (geometry only)"


def describe_results(root: str | Path) -> dict[str, Any]:
    """The OUT of generate, texture or interpolate: what it holds (`results_kind`), how many result folders, the
    run they came from, their names, and whether it has a gallery."""
    root = Path(root)
    folders = _result_folders(root)
    summary = _results_summary(root)
    info = {
        "kind": "results",
        "path": str(root),
        "what": results_kind(summary, folders),
        "results": len(folders),
        "names": [p.name for p in folders],
        "run": summary.get("workdir") if summary else None,
        "gallery": (root / GALLERY).is_file(),
    }
    for key in ("seed", "temperature", "shape", "a", "b"):
        if summary and key in summary:
            info[key] = summary[key]
    return info


def describe_demo(root: str | Path) -> dict[str, Any]:
    """The OUT of `tmnet demo`: its settings (OUT/summary.json), and each thing in it with its description."""
    root = Path(root)
    path = root / SUMMARY
    summary = read_json(path, "missing") if path.is_file() else {}
    summary = summary if isinstance(summary, dict) else {}
    children = []
    for child in _children(root):
        entry: dict[str, Any] = {"name": child.name}
        if child.is_dir():
            inner = _quietly(_describe, child)
            entry["kind"] = inner["kind"] if inner else ("viewer" if child.name == VIEWER_DIR else None)
            entry["info"] = inner
        else:
            entry["kind"] = "file"
            entry["what"] = DEMO_FILES.get(child.name)
        children.append(entry)
    return {
        "kind": "demo",
        "path": str(root),
        "category": summary.get("category"),
        "config": summary.get("config"),
        "run": summary.get("run"),
        "overrides": summary.get("overrides", []),
        "shapes": summary.get("shapes"),
        "total_seconds": summary.get("total_seconds"),
        "children": children,
    }


def is_number(value) -> bool:
    """A finite or infinite real number that is not a bool and not NaN."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value
