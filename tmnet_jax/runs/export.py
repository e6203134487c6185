"""`export_run`: a trained run reduced to what inference reads, for shipping (the packaged demo run).

The copy holds every stage's config.json, eval.json, best.json, import.json and metrics.jsonl, the run's
records (dataset.json, part_vae/groups.json, normalizer.json, latents.npz, texture_vae/parts.json,
encoded/index.json, image_condition/index.json, provenance.json) and, per stage, its newest checkpoint with
the `model` item alone (no optimizer state, no loader position), floating-point parameters stored as
`dtype`. Loading casts them back to the model's own dtype (float32), so nothing downstream changes; the
decoded outputs move by the rounding of the weights, which `tmnet_jax.inference` tests bound.
RUN/export.json records the source, the dtype and each stage's step; training refuses an exported run (it has no
`train` item to resume from).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_folder, atomic_write_json
from tmnet_jax.runs.checkpoints import Checkpoints
from tmnet_jax.runs.layout import ENCODED, IMAGE_CONDITION, RunLayout

# per-stage files kept as they are (the checkpoints are rewritten; tensorboard/ and plots are left out)
STAGE_FILES = ("config.json", "eval.json", "best.json", "import.json", "metrics.jsonl")
EXPORT_DTYPES = ("float32", "float16", "bfloat16")


def _stage_dirs(layout: RunLayout) -> list[str]:
    """Every stage of the run on disk, as layout stage names (part_vae/<group>, sp_vae, ...)."""
    return [s for s in layout.stages_on_disk() if layout.checkpoints_dir(s).is_dir()]


def _cast(tree: Any, dtype: np.dtype) -> Any:
    def cast(x):
        x = np.asarray(x)
        return x.astype(dtype) if np.issubdtype(x.dtype, np.floating) else x

    return jax.tree.map(cast, tree)


# stages kept in float32 whatever the dtype: the TextureVAE is small (about 2 MB) and its decoder turns weight
# rounding straight into texel values (float16 moved decoded texels by up to 7e-4)
EXACT_STAGES = ("texture_vae",)


def export_run(
    workdir: str | Path, dest: str | Path, dtype: str = "float16", exact: tuple[str, ...] = EXACT_STAGES
) -> dict[str, Any]:
    """Write the inference-only copy of run `workdir` to `dest` (which must not exist; written atomically), the
    parameters of stages under `exact` in float32, the others' in dtype. Returns {"stages": {stage: step},
    "bytes": total size of dest, "dtype", "exact"}."""
    if dtype not in EXPORT_DTYPES:
        raise TmnetError(f"export dtype must be one of {', '.join(EXPORT_DTYPES)}, not {dtype!r}")
    layout = RunLayout(workdir)
    if not layout.is_run():
        raise TmnetError(layout.not_a_run() or f"{layout.root}: not a run folder")
    dest = Path(dest)
    if dest.exists():
        raise TmnetError(f"{dest}: already exists; export writes a new folder")
    stages: dict[str, int] = {}
    with atomic_folder(dest) as tmp:
        out = RunLayout(tmp)
        for path in sorted(layout.root.rglob("*")):
            rel = path.relative_to(layout.root)
            if path.is_file() and _is_record(rel):
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(path, tmp / rel)
        for stage in _stage_dirs(layout):
            source = Checkpoints(layout.checkpoints_dir(stage), read_only=True)
            try:
                model, step = source.read_model_item()
            finally:
                source.close()
            target = Checkpoints(out.checkpoints_dir(stage), keep=1)
            try:
                kept = any(stage == e or stage.startswith(e + "/") for e in exact)
                target.save_model_only(_cast(model, np.dtype(np.float32) if kept else jax.numpy.dtype(dtype)), step)
            finally:
                target.close()
            stages[stage] = step
        record = {"source": str(layout.root.resolve()), "dtype": dtype, "exact": list(exact), "stages": stages}
        atomic_write_json(out.export_path, record)
    return {"stages": stages, "bytes": folder_bytes(dest), "dtype": dtype, "exact": list(exact)}


def _is_record(rel: Path) -> bool:
    """Whether a file of the run (path relative to RUN) is copied as it is."""
    parts = rel.parts
    if "checkpoints" in parts or "tensorboard" in parts or "damaged_checkpoints" in parts or "plots" in parts:
        return False
    if parts[0] in (ENCODED, IMAGE_CONDITION):
        return rel.name == "index.json"
    if len(parts) == 1:
        return rel.suffix == ".json"
    return rel.name in STAGE_FILES or rel.name in ("groups.json", "normalizer.json", "latents.npz", "parts.json")


def folder_bytes(folder: str | Path) -> int:
    """Total size in bytes of the files under folder."""
    return sum(os.path.getsize(os.path.join(r, n)) for r, _, names in os.walk(folder) for n in names)
