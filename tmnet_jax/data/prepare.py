"""`tmnet data prepare`: raw shape folders -> a prepared data set (see data/dataset.py).

For every shape: register a box to each part, compute its ACAP features, bake
its RGBA atlas, and the shape's structure codes. Shapes run in parallel worker
processes; a shape that fails is skipped and listed in report.json with its
reason while the rest goes on; a second run skips finished shapes; the
manifest (splits, normalisation ranges of the training split) is rewritten
atomically after every finished shape, so a kill at any moment leaves a valid
data set.
"""

from __future__ import annotations

import hashlib
import os
import time
import traceback
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from tmnet_jax.data.dataset import FORMAT_VERSION, MANIFEST
from tmnet_jax.data.raw import part_files
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_folder, atomic_write_bytes, atomic_write_json, atomic_write_npz
from tmnet_jax.geometry.acap import ROTATION_CHANNELS, SCALE_CHANNELS, FeatureNormalizer, acap_features
from tmnet_jax.geometry.baking import BakeConfig, bake_patches
from tmnet_jax.geometry.box import patches_to_atlas, template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.png import encode_png
from tmnet_jax.geometry.registration import RegistrationConfig, register_to_mesh
from tmnet_jax.geometry.structure import StructureConfig, structure_codes
from tmnet_jax.geometry.textured import concatenate
from tmnet_jax.geometry.textured_io import load_textured


@dataclass(frozen=True)
class PrepareConfig:
    """Everything that decides what `prepare` writes.

    category: the shapes' category. test_fraction: share of shapes in the test
    split (assigned by a hash of the shape name and `split_seed`, so a shape
    keeps its split when the data set grows). registration, bake, structure:
    the geometry settings.
    """

    category: str
    test_fraction: float = 0.1
    split_seed: int = 0
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    bake: BakeConfig = field(default_factory=BakeConfig)
    structure: StructureConfig = field(default_factory=StructureConfig)


def split_of(name: str, test_fraction: float, seed: int) -> str:
    """'test' or 'train' for a shape name, stable across runs and data-set sizes."""
    digest = hashlib.sha256(f"{seed}:{name}".encode()).digest()
    return "test" if int.from_bytes(digest[:8], "big") / 2**64 < test_fraction else "train"


def prepare_shape(raw: Path, out_shapes: Path, config: PrepareConfig) -> dict:
    """Process one raw shape folder into out_shapes/<name>/ (atomically); returns its summary."""
    start = time.perf_counter()
    cat = get_category(config.category)
    box = template_box(cat.name, l=config.bake.l)
    files = part_files(raw, cat.name)
    if cat.seed not in files:
        raise TmnetError(
            f"{raw}: missing part file for the seed part {cat.seed!r} (e.g. {cat.seed}.obj); its texture conditions "
            "all others"
        )
    parts = {}
    for part, path in sorted(files.items(), key=lambda kv: cat.part_index(kv[0])):
        pieces = [m for _, m in load_textured(path)]
        parts[part] = concatenate(pieces, source=str(path)) if len(pieces) > 1 else pieces[0]
    whole = concatenate(list(parts.values()))
    n, nv = cat.num_parts, box.num_vertices
    vertices = np.zeros((n, nv, 3), np.float32)
    features = np.zeros((n, nv, 9), np.float32)
    exists = np.zeros(n, np.uint8)
    atlases, boxes, ranges = {}, {}, []
    seconds = {"registration": 0.0, "features": 0.0, "bake": 0.0}
    for part, textured in parts.items():
        i = cat.part_index(part)
        t0 = time.perf_counter()
        v = register_to_mesh(textured.mesh, box, config.registration).vertices
        t1 = time.perf_counter()
        f = acap_features(v, box=box)
        t2 = time.perf_counter()
        atlases[part] = patches_to_atlas(bake_patches(v, box, textured, whole, config.bake))
        t3 = time.perf_counter()
        seconds["registration"] += t1 - t0
        seconds["features"] += t2 - t1
        seconds["bake"] += t3 - t2
        vertices[i], features[i], exists[i] = v, f, 1
        boxes[part] = Mesh(v, np.asarray(box.faces), part)
        ranges.append(f)
    structure = structure_codes(boxes, cat, config.structure).astype(np.float32)
    all_f = np.concatenate(ranges)
    summary = {
        "name": raw.name,
        "parts": list(parts),
        "rot_range": [float(all_f[:, ROTATION_CHANNELS].min()), float(all_f[:, ROTATION_CHANNELS].max())],
        "scale_range": [float(all_f[:, SCALE_CHANNELS].min()), float(all_f[:, SCALE_CHANNELS].max())],
        "seconds": {k: round(v, 3) for k, v in seconds.items()} | {"total": round(time.perf_counter() - start, 3)},
    }
    with atomic_folder(out_shapes / raw.name) as tmp:
        atomic_write_npz(
            tmp / "geometry.npz",
            part_names=np.array(cat.parts),
            exists=exists,
            vertices=vertices,
            features=features,
            structure=structure,
        )
        for part, atlas in atlases.items():
            atomic_write_bytes(tmp / f"atlas_{part}.png", encode_png(atlas))
        atomic_write_json(tmp / "summary.json", summary)
    return summary


def _prepare_one(raw: str, out_shapes: str, config: PrepareConfig) -> tuple[str, dict | None, str | None]:
    """Worker entry: (name, summary or None, failure reason or None); never raises for a bad shape."""
    name = Path(raw).name
    try:
        return name, prepare_shape(Path(raw), Path(out_shapes), config), None
    except TmnetError as exc:
        return name, None, str(exc)
    except Exception as exc:  # an unexpected failure of one shape must not stop the batch
        return name, None, f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3).splitlines()[-2].strip()}"


def raw_shapes(raw: Path) -> list[Path]:
    """The shape folders of a raw data set (sub-folders, sorted; hidden ones skipped)."""
    if not raw.is_dir():
        raise TmnetError(f"{raw}: raw data folder does not exist")
    found = sorted(p for p in raw.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not found:
        raise TmnetError(f"{raw}: holds no shape folder")
    return found


def _summaries(out: Path) -> dict[str, dict]:
    import json

    done = {}
    shapes = out / "shapes"
    for folder in sorted(shapes.iterdir()) if shapes.exists() else []:
        path = folder / "summary.json"
        if not folder.name.startswith(".") and path.exists():
            done[folder.name] = json.loads(path.read_text())
    return done


def write_manifest(out: Path, config: PrepareConfig, done: dict[str, dict]) -> dict:
    """Manifest of the finished shapes: splits and the training split's feature ranges."""
    cat = get_category(config.category)
    splits = {"train": [], "test": []}
    for name in sorted(done):
        splits[split_of(name, config.test_fraction, config.split_seed)].append(name)
    train = [done[n] for n in splits["train"]] or list(done.values())
    if train:
        ranges = FeatureNormalizer(
            min(s["rot_range"][0] for s in train),
            max(s["rot_range"][1] for s in train),
            min(s["scale_range"][0] for s in train),
            max(s["scale_range"][1] for s in train),
        ).to_dict()
    else:
        ranges = FeatureNormalizer.authors_chair().to_dict()
    box = template_box(cat.name, l=config.bake.l)
    manifest = {
        "format_version": FORMAT_VERSION,
        "category": cat.name,
        "parts": list(cat.parts),
        "seed_part": cat.seed,
        "template": {"grid": list(cat.grid), "vertices": box.num_vertices, "triangles": len(box.faces)},
        "l": config.bake.l,
        "splits": splits,
        "ranges": ranges,
        "ranges_from": "train" if splits["train"] else "all",
        "config": asdict(config),
    }
    atomic_write_json(out / MANIFEST, manifest)
    return manifest


def prepare(raw: str | Path, out: str | Path, config: PrepareConfig, workers: int = 1, progress=None) -> dict:
    """Prepare every raw shape not yet in `out`; returns {"done", "skipped", "failed", "seconds"}."""
    raw, out = Path(raw), Path(out)
    shapes = raw_shapes(raw)
    (out / "shapes").mkdir(parents=True, exist_ok=True)
    done = _summaries(out)
    todo = [p for p in shapes if p.name not in done]
    failed: list[dict] = []
    write_manifest(out, config, done)
    start = time.perf_counter()

    def finish(name, summary, reason):
        if summary is not None:
            done[name] = summary
            write_manifest(out, config, done)
        else:
            failed.append({"name": name, "path": str(raw / name), "reason": reason})
        atomic_write_json(out / "report.json", {"failed": failed, "done": len(done)})
        if progress is not None:
            progress(name, reason)

    if workers <= 1:
        for path in todo:
            finish(*_prepare_one(str(path), str(out / "shapes"), config))
    else:
        saved = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
        os.environ.update({k: "1" for k in saved})  # one BLAS thread per worker process
        try:
            with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
                futures = [pool.submit(_prepare_one, str(p), str(out / "shapes"), config) for p in todo]
                for future in as_completed(futures):
                    finish(*future.result())
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    atomic_write_json(out / "report.json", {"failed": failed, "done": len(done)})
    return {
        "done": len(done),
        "new": len(todo) - len(failed),
        "skipped": len(shapes) - len(todo),
        "failed": failed,
        "seconds": round(time.perf_counter() - start, 2),
    }
