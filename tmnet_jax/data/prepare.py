"""`tmnet data prepare`: raw shape folders -> a prepared data set (see data/dataset.py).

For every shape: register a box to each part, compute its ACAP features, bake
its RGBA atlas (RGB for a category of 3 channels), and the shape's structure codes. Shapes run in parallel worker
processes; a shape that fails (or whose worker is killed) is skipped and listed
in report.json with its reason while the rest goes on. A second run resumes: a
shape counts as done only when its summary.json records the same settings and
every file it wrote still matches its recorded sha256 (a damaged shape is
redone); a resume with other settings than the manifest's is refused unless
`redo` rebuilds every shape. The manifest (splits, normalisation ranges of the
training split) is rewritten atomically after every finished shape, so a kill at
any moment leaves a valid data set, and a lock file keeps a second process out.
"""

from __future__ import annotations

import hashlib
import json
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tmnet_jax.data.dataset import FORMAT_VERSION, MANIFEST
from tmnet_jax.data.raw import load_raw_textured, part_files
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_folder, atomic_write_bytes, atomic_write_json, file_digest
from tmnet_jax.geometry.acap import ROTATION_CHANNELS, SCALE_CHANNELS, FeatureNormalizer, acap_features
from tmnet_jax.geometry.baking import BakeConfig, bake_patches
from tmnet_jax.geometry.box import patches_to_atlas, template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.png import encode_png
from tmnet_jax.geometry.registration import RegistrationConfig, register_to_mesh
from tmnet_jax.geometry.structure import StructureConfig, structure_codes
from tmnet_jax.geometry.textured import concatenate
from tmnet_jax.resume import check_same_settings, fingerprint
from tmnet_jax.workers import process_map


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
    if cat.seed not in part_files(raw, cat.name):
        raise TmnetError(
            f"{raw}: missing part file for the seed part {cat.seed!r} (e.g. {cat.seed}.obj); its texture conditions "
            "all others"
        )
    parts = load_raw_textured(raw, cat.name)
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
        # baked as RGBA (alpha marks holes); a category without holes (cars) keeps RGB
        atlases[part] = patches_to_atlas(bake_patches(v, box, textured, whole, config.bake))[..., : cat.channels]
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
    geometry = {"part_names": np.array(cat.parts), "exists": exists, "vertices": vertices, "features": features}
    write_shape_folder(out_shapes / raw.name, geometry | {"structure": structure}, atlases, summary, settings(config))
    return summary


def settings(config: PrepareConfig) -> dict:
    """The JSON form of a PrepareConfig: what the manifest records and a resume must match."""
    return json.loads(json.dumps(asdict(config)))


def write_shape_folder(folder: Path, geometry: dict, atlases: dict, summary: dict, shape_settings: dict) -> None:
    """Write DATASET/shapes/<name>/ atomically: geometry.npz, atlas_<part>.png, and summary.json, to which the
    settings' fingerprint and the sha256 of every other file are added (what a resume checks)."""
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **geometry)
    files = {"geometry.npz": buffer.getvalue()}
    files |= {f"atlas_{part}.png": encode_png(atlas) for part, atlas in atlases.items()}
    summary = summary | {
        "settings": fingerprint(shape_settings),
        "files": {name: hashlib.sha256(data).hexdigest() for name, data in files.items()},
    }
    with atomic_folder(folder) as tmp:
        for name, data in files.items():
            atomic_write_bytes(tmp / name, data)
        atomic_write_json(tmp / "summary.json", summary)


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


def damage(folder: Path, shape_settings: dict, legacy: bool = True) -> tuple[dict | None, str | None]:
    """(summary, None) for an intact finished shape folder, (None, why it must be redone) otherwise: no or
    unreadable summary.json, other settings, or a file missing or failing its recorded sha256. legacy: trust a
    folder written before summaries recorded settings and checksums when its files are there."""
    path = folder / "summary.json"
    if not path.exists():
        return None, "unfinished"
    try:
        summary = json.loads(path.read_text())
        if not isinstance(summary, dict):
            raise ValueError("not an object")
    except (ValueError, UnicodeDecodeError) as exc:
        return None, f"{path} is damaged ({exc})"
    if "files" not in summary:
        return (summary, None) if legacy and (folder / "geometry.npz").exists() else (None, "written by an older tmnet")
    if summary.get("settings") != fingerprint(shape_settings):
        return None, "written with other settings"
    for name, digest in summary["files"].items():
        file = folder / name
        if not file.exists():
            return None, f"{file} is missing"
        if file_digest(file) != digest:
            return None, f"{file} fails its checksum"
    return summary, None


def finished_shapes(out: Path, shape_settings: dict, legacy: bool = True) -> tuple[dict[str, dict], dict[str, str]]:
    """({name: summary} of the intact finished shapes of OUT/shapes, {name: why it is redone} of the damaged
    ones); see `damage`."""
    done, damaged = {}, {}
    shapes = out / "shapes"
    for folder in sorted(shapes.iterdir()) if shapes.exists() else []:
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        summary, why = damage(folder, shape_settings, legacy)
        if summary is not None:
            done[folder.name] = summary
        elif why != "unfinished":
            damaged[folder.name] = why
    return done, damaged


def check_resume(out: Path, new_settings: dict, redo: bool, flag: str = "--redo") -> None:
    """ResumeMismatchError when OUT's manifest was written with other settings (unless `redo`)."""
    path = out / MANIFEST
    if redo or not path.exists():
        return
    try:
        old = json.loads(path.read_text()).get("config")
    except (ValueError, UnicodeDecodeError, AttributeError):
        return  # a damaged manifest is rewritten from the shapes
    if isinstance(old, dict):
        check_same_settings(
            str(path),
            old,
            new_settings,
            f"use the same settings to resume, {flag} to rebuild every shape with the new ones, or another --out",
        )


def write_manifest(
    out: Path, config: PrepareConfig, done: dict[str, dict], recorded: dict | None = None, raw: Path | None = None
) -> dict:
    """Manifest of the finished shapes: splits and the training split's feature ranges. recorded: the settings
    recorded as its "config" (default: `settings(config)`); raw: the raw folder the shapes came from (kept as
    "raw": where `tmnet eval` finds the ground-truth meshes)."""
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
        "channels": cat.channels,
        "splits": splits,
        "ranges": ranges,
        "ranges_from": "train" if splits["train"] else "all",
        "config": recorded if recorded is not None else settings(config),
    }
    if raw is not None:
        manifest["raw"] = str(Path(raw).resolve())
    atomic_write_json(out / MANIFEST, manifest)
    return manifest


def prepare(
    raw: str | Path, out: str | Path, config: PrepareConfig, workers: int = 1, progress=None, redo: bool = False
) -> dict:
    """Prepare every raw shape not yet intact in `out`; returns {"done", "new", "skipped", "redone", "failed",
    "seconds"}. redo: rebuild shapes written with other settings instead of refusing (ResumeMismatchError)."""
    raw, out = Path(raw), Path(out)
    shapes = raw_shapes(raw)
    new_settings = settings(config)
    with FolderLock(out, "data set"):
        check_resume(out, new_settings, redo)
        (out / "shapes").mkdir(parents=True, exist_ok=True)
        done, damaged = finished_shapes(out, new_settings, legacy=not redo)
        todo = [p for p in shapes if p.name not in done]
        redone = {p.name: damaged[p.name] for p in todo if p.name in damaged}
        # shapes of an earlier raw folder that cannot be redone from this one are left out of the manifest
        failed: list[dict] = []
        write_manifest(out, config, done, raw=raw)
        start = time.perf_counter()

        def finish(name, summary, reason):
            if summary is not None:
                done[name] = summary
                write_manifest(out, config, done, raw=raw)
            else:
                failed.append({"name": name, "path": str(raw / name), "reason": reason})
            atomic_write_json(out / "report.json", {"failed": failed, "redone": redone, "done": len(done)})
            if progress is not None:
                progress(name, reason)

        if workers <= 1:
            for path in todo:
                finish(*_prepare_one(str(path), str(out / "shapes"), config))
        else:
            tasks = [(str(p), str(out / "shapes"), config) for p in todo]
            for index, result, reason in process_map(_prepare_one, tasks, workers):
                finish(*(result if result is not None else (todo[index].name, None, reason)))
        atomic_write_json(out / "report.json", {"failed": failed, "redone": redone, "done": len(done)})
    return {
        "done": len(done),
        "new": len(todo) - len(failed),
        "skipped": len(shapes) - len(todo),
        "redone": redone,
        "failed": failed,
        "seconds": round(time.perf_counter() - start, 2),
    }
