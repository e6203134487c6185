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

`shard=(K, N)` prepares only the shapes whose name hashes to shard K of N (`shard_of`), into a data set of
its own whose manifest records the shard; `tmnet data merge` (data/merge.py) joins the N shards into the
data set one unsharded run would have written.
"""

from __future__ import annotations

import hashlib
import json
import re
import time
import traceback
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from tmnet_jax.data.augment import SEPARATOR, AugmentConfig, augmented_parts, base_name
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
    the geometry settings. augment: mirrored and rescaled copies of the
    training shapes (data/augment.py).
    """

    category: str
    test_fraction: float = 0.1
    split_seed: int = 0
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    bake: BakeConfig = field(default_factory=BakeConfig)
    structure: StructureConfig = field(default_factory=StructureConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)


def split_of(name: str, test_fraction: float, seed: int) -> str:
    """'test' or 'train' for a shape name, stable across runs and data-set sizes; an augmented copy's is the
    split of the shape it comes from."""
    digest = hashlib.sha256(f"{seed}:{base_name(name)}".encode()).digest()
    return "test" if int.from_bytes(digest[:8], "big") / 2**64 < test_fraction else "train"


def shard_of(name: str, count: int) -> int:
    """The shard (0 ... count-1) of a shape name: a hash of the name alone (independent of the split), so a
    shape keeps its shard when shapes are added to RAW."""
    digest = hashlib.sha256(f"shard:{base_name(name)}".encode()).digest()
    return int.from_bytes(digest[:8], "big") % count


def check_shard(shard) -> tuple[int, int] | None:
    """`shard` as (K, N) with 0 <= K < N, or None for no sharding; TmnetError otherwise."""
    if shard is None:
        return None
    ints = isinstance(shard, (tuple, list)) and len(shard) == 2
    if not (ints and all(isinstance(v, int) and not isinstance(v, bool) for v in shard) and 0 <= shard[0] < shard[1]):
        raise TmnetError(f"shard {shard!r}: expected (K, N) with 0 <= K < N, e.g. (0, 4)")
    return int(shard[0]), int(shard[1])


def parse_shard(text: str) -> tuple[int, int]:
    """(K, N) from the text "K/N" of `--shard`; TmnetError naming the value when it is not two integers with
    0 <= K < N."""
    match = re.fullmatch(r"([0-9]{1,9})/([0-9]{1,9})", text.strip())
    if match is None or not int(match[1]) < int(match[2]):
        raise TmnetError(f"--shard {text!r}: expected K/N with 0 <= K < N, e.g. 0/4 (shard 0 of 4)")
    return int(match[1]), int(match[2])


def in_shard(name: str, shard: tuple[int, int] | None) -> bool:
    """Whether a shape belongs to shard (K, N) (every shape does when `shard` is None)."""
    return shard is None or shard_of(name, shard[1]) == shard[0]


def prepare_shape(raw: Path, out_shapes: Path, config: PrepareConfig, variant: str | None = None) -> dict:
    """Process one raw shape folder, or its augmented copy `variant` (data/augment.py), into out_shapes/<name>/
    (atomically); returns its summary."""
    start = time.perf_counter()
    cat = get_category(config.category)
    box = template_box(cat.name, l=config.bake.l)
    if cat.seed not in part_files(raw, cat.name):
        raise TmnetError(
            f"{raw}: missing part file for the seed part {cat.seed!r} (e.g. {cat.seed}.obj); its texture conditions "
            "all others"
        )
    parts = augmented_parts(load_raw_textured(raw, cat.name), variant, cat.name)
    name = raw.name + (f"{SEPARATOR}{variant}" if variant else "")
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
        "name": name,
        "parts": list(parts),
        "rot_range": [float(all_f[:, ROTATION_CHANNELS].min()), float(all_f[:, ROTATION_CHANNELS].max())],
        "scale_range": [float(all_f[:, SCALE_CHANNELS].min()), float(all_f[:, SCALE_CHANNELS].max())],
        "seconds": {k: round(v, 3) for k, v in seconds.items()} | {"total": round(time.perf_counter() - start, 3)},
    }
    geometry = {"part_names": np.array(cat.parts), "exists": exists, "vertices": vertices, "features": features}
    write_shape_folder(out_shapes / name, geometry | {"structure": structure}, atlases, summary, settings(config))
    return summary


def settings(config: PrepareConfig) -> dict:
    """The JSON form of a PrepareConfig: what the manifest records and a resume must match (without
    augmentation, as data sets prepared before it existed record it: they stay valid)."""
    recorded = json.loads(json.dumps(asdict(config)))
    if config.augment == AugmentConfig():
        del recorded["augment"]
    return recorded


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


def _prepare_one(
    raw: str, out_shapes: str, config: PrepareConfig, variant: str | None = None
) -> tuple[str, dict | None, str | None]:
    """Worker entry: (name, summary or None, failure reason or None); never raises for a bad shape."""
    name = Path(raw).name + (f"{SEPARATOR}{variant}" if variant else "")
    try:
        return name, prepare_shape(Path(raw), Path(out_shapes), config, variant), None
    except TmnetError as exc:
        return name, None, str(exc)
    except Exception as exc:  # an unexpected failure of one shape must not stop the batch
        return name, None, f"{type(exc).__name__}: {exc} | {traceback.format_exc(limit=3).splitlines()[-2].strip()}"


def job_name(raw: Path, variant: str | None) -> str:
    """The data set name of a raw shape folder or of its augmented copy `variant`."""
    return raw.name + (f"{SEPARATOR}{variant}" if variant else "")


def shape_jobs(shapes: list[Path], config: PrepareConfig) -> list[tuple[Path, str | None]]:
    """[(raw folder, variant or None)]: every raw shape, then the augmented copies of the training shapes."""
    variants = config.augment.variants()
    copies = [
        (p, v) for p in shapes if split_of(p.name, config.test_fraction, config.split_seed) == "train" for v in variants
    ]
    return [(p, None) for p in shapes] + copies


def raw_shapes(raw: Path, shard: tuple[int, int] | None = None) -> list[Path]:
    """The shape folders of a raw data set (sub-folders, sorted; hidden ones skipped), those of one shard
    (K, N) when given (possibly none)."""
    if not raw.is_dir():
        raise TmnetError(f"{raw}: raw data folder does not exist")
    found = sorted(p for p in raw.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not found:
        raise TmnetError(f"{raw}: holds no shape folder")
    return [p for p in found if in_shard(p.name, shard)]


def damage(folder: Path, shape_settings: dict) -> tuple[dict | None, str | None]:
    """(summary, None) for an intact finished shape folder, (None, why it must be redone) otherwise: no or
    unreadable summary.json, one without checksums, other settings, or a file missing or failing its recorded
    sha256."""
    path = folder / "summary.json"
    if not path.exists():
        return None, "unfinished"
    try:
        summary = json.loads(path.read_text())
        if not isinstance(summary, dict):
            raise ValueError("not an object")
    except (ValueError, UnicodeDecodeError) as exc:
        return None, f"{path} is damaged ({exc})"
    if not isinstance(summary.get("files"), dict):
        return None, f"{path} records no checksums"
    if summary.get("settings") != fingerprint(shape_settings):
        return None, "written with other settings"
    for name, digest in summary["files"].items():
        file = folder / name
        if not file.exists():
            return None, f"{file} is missing"
        if file_digest(file) != digest:
            return None, f"{file} fails its checksum"
    return summary, None


def finished_shapes(out: Path, shape_settings: dict) -> tuple[dict[str, dict], dict[str, str]]:
    """({name: summary} of the intact finished shapes of OUT/shapes, {name: why it is redone} of the damaged
    ones); see `damage`."""
    done, damaged = {}, {}
    shapes = out / "shapes"
    for folder in sorted(shapes.iterdir()) if shapes.exists() else []:
        if folder.name.startswith(".") or not folder.is_dir():
            continue
        summary, why = damage(folder, shape_settings)
        if summary is not None:
            done[folder.name] = summary
        elif why != "unfinished":
            damaged[folder.name] = why
    return done, damaged


def check_resume(
    out: Path, new_settings: dict, redo: bool, flag: str = "--redo", shard: tuple[int, int] | None = None
) -> None:
    """ResumeMismatchError when OUT's manifest was written with other settings or as another shard (unless
    `redo`)."""
    path = out / MANIFEST
    if redo or not path.exists():
        return
    try:
        manifest = json.loads(path.read_text())
        old = manifest.get("config")
    except (ValueError, UnicodeDecodeError, AttributeError):
        return  # a damaged manifest is rewritten from the shapes
    if isinstance(old, dict):
        check_same_settings(
            str(path),
            old | {"shard": manifest.get("shard")},
            new_settings | {"shard": list(shard) if shard else None},
            f"use the same settings to resume, {flag} to rebuild every shape with the new ones, or another --out",
        )


def write_manifest(
    out: Path,
    config: PrepareConfig,
    done: dict[str, dict],
    recorded: dict | None = None,
    raw: Path | None = None,
    shard: tuple[int, int] | None = None,
) -> dict:
    """Write OUT's manifest (see `build_manifest`) atomically and return it. recorded: the settings recorded as
    its "config" (default: `settings(config)`); raw: the raw folder the shapes came from."""
    recorded = recorded if recorded is not None else settings(config)
    manifest = build_manifest(recorded, done, str(Path(raw).resolve()) if raw is not None else None, shard)
    atomic_write_json(out / MANIFEST, manifest)
    return manifest


def build_manifest(
    recorded: dict, done: dict[str, dict], raw: str | None = None, shard: tuple[int, int] | None = None
) -> dict:
    """The manifest of a data set of the finished shapes `done` ({name: summary}; their `rot_range` and
    `scale_range` count) prepared with the settings `recorded` (`settings` of a PrepareConfig, kept as its
    "config"): splits by name hash and the feature ranges of the training split. raw: the raw folder (kept as
    "raw": where `tmnet eval` finds the ground-truth meshes); shard: (K, N) of a shard. What `prepare` and
    `merge` both write, so that merged shards get exactly the manifest of one unsharded run."""
    cat = get_category(recorded["category"])
    splits = {"train": [], "test": []}
    for name in sorted(done):
        splits[split_of(name, recorded["test_fraction"], recorded["split_seed"])].append(name)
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
    l = recorded["bake"]["l"]
    box = template_box(cat.name, l=l)
    manifest = {
        "format_version": FORMAT_VERSION,
        "category": cat.name,
        "parts": list(cat.parts),
        "seed_part": cat.seed,
        "template": {"grid": list(cat.grid), "vertices": box.num_vertices, "triangles": len(box.faces)},
        "l": l,
        "channels": cat.channels,
        "splits": splits,
        "ranges": ranges,
        "ranges_from": "train" if splits["train"] else "all",
        "config": recorded,
    }
    if shard is not None:
        manifest["shard"] = list(shard)
    if raw is not None:
        manifest["raw"] = raw
    return manifest


def prepare(
    raw: str | Path,
    out: str | Path,
    config: PrepareConfig,
    workers: int = 1,
    progress=None,
    redo: bool = False,
    shard: tuple[int, int] | None = None,
) -> dict:
    """Prepare every raw shape not yet intact in `out`; returns {"done", "new", "skipped", "redone", "failed",
    "seconds"}. redo: rebuild shapes written with other settings instead of refusing (ResumeMismatchError).
    shard: (K, N) to prepare only shard K of N (`shard_of`); a resume must name the same shard."""
    raw, out = Path(raw), Path(out)
    shard = check_shard(shard)
    shapes = raw_shapes(raw, shard)
    new_settings = settings(config)
    with FolderLock(out, "data set"):
        check_resume(out, new_settings, redo, shard=shard)
        (out / "shapes").mkdir(parents=True, exist_ok=True)
        done, damaged = finished_shapes(out, new_settings)
        # a --redo from another shard leaves that shard's folders on disk, out of this manifest
        done = {name: summary for name, summary in done.items() if in_shard(name, shard)}
        jobs = shape_jobs(shapes, config)
        todo = [(p, v) for p, v in jobs if job_name(p, v) not in done]
        redone = {job_name(p, v): damaged[job_name(p, v)] for p, v in todo if job_name(p, v) in damaged}
        # shapes of an earlier raw folder that cannot be redone from this one are left out of the manifest
        failed: list[dict] = []
        write_manifest(out, config, done, raw=raw, shard=shard)
        start = time.perf_counter()

        def finish(name, summary, reason):
            if summary is not None:
                done[name] = summary
                write_manifest(out, config, done, raw=raw, shard=shard)
            else:
                failed.append({"name": name, "path": str(raw / base_name(name)), "reason": reason})
            atomic_write_json(out / "report.json", {"failed": failed, "redone": redone, "done": len(done)})
            if progress is not None:
                progress(name, reason)

        if workers <= 1:
            for path, variant in todo:
                finish(*_prepare_one(str(path), str(out / "shapes"), config, variant))
        else:
            tasks = [(str(p), str(out / "shapes"), config, v) for p, v in todo]
            for index, result, reason in process_map(_prepare_one, tasks, workers):
                finish(*(result if result is not None else (job_name(*todo[index]), None, reason)))
        atomic_write_json(out / "report.json", {"failed": failed, "redone": redone, "done": len(done)})
    return {
        "done": len(done),
        "new": len(todo) - len(failed),
        "skipped": len(jobs) - len(todo),
        "redone": redone,
        "failed": failed,
        "seconds": round(time.perf_counter() - start, 2),
    }
