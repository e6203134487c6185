"""`tmnet data import-mesh`: chairs and tables from any mesh files (OBJ, GLB, glTF, PLY, ...) as raw shape folders.

Every file is one model. Its pieces (connected components, small ones merged) are brought to the metric
frame (`to_metric_frame`), segmented and named by the rules of data/labelling.py, and written as
OUT/<name>/<part>.obj, each part's pieces as objects p00, p01, ... (their numbers in the review page and in
labels.json). Each folder also holds source.json (the file, its sha256) and labels.json (the pieces of each
part, whether they were cut, which corrections were applied).

Labels a person supplies (`--labels-from LABELS.json`) win over the rules:

    {"shape name": {"p03": "back", "p07": "hand_1"},   # correct single pieces of the automatic labelling
     "other shape": {"Seat": "seat", "Backrest": "back", "Legs": "leg_ver_1"},   # name the file's own groups
     "third shape": "skip"}                              # leave a shape out

Keys "pNN" rename pieces of the automatic labelling (the numbers the review page shows; the labelling is
deterministic, so they are the same in the next import); any other keys name the file's objects / groups,
and then no rule runs (groups left out join the nearest named part). A correction that names an unknown piece
or part skips the shape with the reason. One bad file is skipped and listed in OUT/import_mesh_<category>.json;
the others go on.
"""

from __future__ import annotations

import json
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tmnet_jax.data.importers.labelling import (
    LabelError,
    Labelling,
    describe_pieces,
    label_parts,
    name_remaining,
)
from tmnet_jax.data.importers.review import REVIEW_DIR, render_review_image, write_review_page
from tmnet_jax.data.raw import MESH_SUFFIXES
from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_folder, atomic_write_json, file_digest
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.mesh_io import exception_line
from tmnet_jax.geometry.parts import SplitConfig
from tmnet_jax.geometry.textured import TexturedMesh, concatenate
from tmnet_jax.geometry.textured_io import load_textured

# metres, for a model without a known height
DEFAULT_HEIGHT_M = {"chair": 0.9, "table": 0.75}
PIECE_KEY = re.compile(r"p\d{2,}")
# How a file's axes map to ours (y up, +z front): rows of the rotation for each --up / --front.
UP_AXES = ("y", "z", "-z", "x", "-x", "-y")
FRONT_AXES = ("+z", "-z", "+x", "-x", "+y", "-y")
SPLIT = SplitConfig(max_parts=24)


class CorrectionsError(TmnetError, ValueError):
    """A labels file that cannot be used."""


def _axis(name: str) -> np.ndarray:
    sign = -1.0 if name.startswith("-") else 1.0
    return sign * np.eye(3)["xyz".index(name.lstrip("+-"))]


def orientation(up: str = "y", front: str = "+z") -> np.ndarray:
    """(3, 3) rotation taking a file's `up` axis to +y and its `front` axis to +z."""
    u, f = _axis(up), _axis(front)
    if abs(float(u @ f)) > 0.5:
        raise TmnetError(f"--up {up} and --front {front} must be different axes")
    return np.stack([np.cross(u, f), u, f])  # rows: where x, y, z come from


def transformed(mesh: TexturedMesh, matrix: np.ndarray, offset: np.ndarray | None = None) -> TexturedMesh:
    """A mesh with vertices v -> (v - offset) @ matrix.T ((3, 3) and (3,); faces, UVs and materials kept)."""
    vertices = mesh.vertices if offset is None else mesh.vertices - offset
    return TexturedMesh(
        vertices @ matrix.T, mesh.faces, mesh.materials, mesh.face_material, mesh.uv, mesh.vertex_colors, mesh.source
    )


def to_metric_frame(meshes: list[TexturedMesh], height_m: float) -> list[TexturedMesh]:
    """Scale meshes together (uniformly) to a bounding-box height of height_m, centred in x and z, min y = 0."""
    vertices = np.concatenate([m.vertices for m in meshes])
    lo, hi = vertices.min(0), vertices.max(0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # a huge modelRotation overflows
        raise LabelError("the model's vertices are not finite after its rotation")
    if hi[1] - lo[1] <= 0:
        raise LabelError("the model has no height (all vertices at one y)")
    scale = height_m / (hi[1] - lo[1])
    if not (np.isfinite(scale) and scale > 0):
        raise LabelError(f"the model's height {hi[1] - lo[1]:g} cannot be scaled to {height_m:g} m")
    origin = np.array([0.5 * (lo[0] + hi[0]), lo[1], 0.5 * (lo[2] + hi[2])])
    return [transformed(m, scale * np.eye(3), origin) for m in meshes]


def read_corrections(path: str | Path, category: str) -> dict[str, dict[str, str] | str]:
    """The labels file (module docstring) as {shape: {piece or group: part} or "skip"}; CorrectionsError naming
    the file and the first problem when it is not JSON of that form or names a part the category lacks."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CorrectionsError(f"{path}: not a readable JSON labels file ({exception_line(exc)})") from None
    if not isinstance(data, dict):
        raise CorrectionsError(f'{path}: must hold an object {{shape: {{piece: part}} or "skip"}}')
    parts = set(get_category(category).parts)
    for shape, value in data.items():
        if value == "skip":
            continue
        if not isinstance(value, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in value.items()):
            raise CorrectionsError(f'{path}: {shape!r} must map piece or group names to part names, or be "skip"')
        unknown = sorted(set(value.values()) - parts)
        if unknown:
            raise CorrectionsError(f"{path}: {shape!r} names {unknown[0]!r}, not a {category} part ({sorted(parts)})")
    return data


@dataclass(frozen=True)
class Named:
    """A labelled model ready to write: pieces, {part: piece indices}, how (method), and what was corrected."""

    pieces: list[TexturedMesh]
    parts: dict[str, list[int]]
    segmented: bool
    method: str
    corrections: dict[str, str]


def names_groups(corrections: dict[str, str] | None) -> bool:
    """Whether a shape's corrections name the file's own groups (any key that is not a piece number pNN)."""
    return bool(corrections) and not all(PIECE_KEY.fullmatch(k) for k in corrections)


def _corrected(labelling: Labelling, corrections: dict[str, str]) -> Named:
    n = len(labelling.pieces)
    piece_part = {i: part for part, indices in labelling.parts.items() for i in indices}
    for key, part in corrections.items():
        index = int(key[1:])
        if index >= n:
            raise LabelError(f"the labels file names piece {key}, but the model has pieces p00..p{n - 1:02d}")
        piece_part[index] = part
    parts: dict[str, list[int]] = {}
    for i in range(n):
        parts.setdefault(piece_part[i], []).append(i)
    method = "rules, corrected" if corrections else "rules"
    return Named(labelling.pieces, parts, labelling.segmented, method, dict(corrections))


def _by_groups(groups: list[tuple[str, TexturedMesh]], corrections: dict[str, str]) -> Named:
    merged: dict[str, list[TexturedMesh]] = {}
    for name, mesh in groups:
        merged.setdefault(name, []).append(mesh)
    missing = sorted(set(corrections) - set(merged))
    if missing:
        raise LabelError(
            f"the labels file names {missing[0]!r}, which is neither a piece (pNN) nor a group of the file "
            f"({', '.join(sorted(merged)[:12])})"
        )
    names = list(merged)
    pieces = [concatenate(merged[k], source=k) if len(merged[k]) > 1 else merged[k][0] for k in names]
    described = describe_pieces(pieces)
    named = {}
    for k, name in enumerate(names):
        if name in corrections:
            named.setdefault(corrections[name], []).append(described[k])
    parts = name_remaining(named, described)
    return Named(pieces, parts, False, "labels file", dict(corrections))


def name_model(
    pieces: list[TexturedMesh], groups: list[tuple[str, TexturedMesh]] | None, category: str, corrections
) -> Named:
    """Label a model's pieces (in the metric frame): by the rules, corrected by `corrections` {pNN: part}, or by
    `corrections` {group: part} over `groups` [(group name, mesh)] (also in the metric frame)."""
    corrections = corrections or {}
    if names_groups(corrections):
        if groups is None:
            raise LabelError("the labels file names groups, but this model's file has no named groups")
        return _by_groups(groups, corrections)
    return _corrected(label_parts(pieces, category), corrections)


def write_shape(final: Path, named: Named, category: str, source: dict, review: bool = False) -> Path:
    """Write a labelled model as FINAL/<part>.obj (pieces as objects pNN) + source.json + labels.json, atomically;
    with `review`, also its review image (data/review.py) beside FINAL, in .review/<name>.png."""
    if review:
        render_review_image(named.pieces, named.parts, final.parent / REVIEW_DIR / f"{final.name}.png")
    with atomic_folder(final) as shape_dir:
        for part, indices in named.parts.items():
            export_obj({f"p{i:02d}": named.pieces[i] for i in indices}, shape_dir, stem=part)
        atomic_write_json(shape_dir / "source.json", source)
        atomic_write_json(
            shape_dir / "labels.json",
            {
                "category": category,
                "pieces": len(named.pieces),
                "segmented": named.segmented,
                "method": named.method,
                "corrections": named.corrections,
                "parts": named.parts,
            },
        )
    return final


def drop_earlier_import(folder: Path) -> bool:
    """Remove a shape folder an earlier import wrote (it holds labels.json), for a shape now marked "skip";
    True when there was one. Folders the import did not write are left alone."""
    if (folder / "labels.json").is_file():
        shutil.rmtree(folder)
        return True
    return False


def skip_marked(folder: Path) -> LabelError:
    """The LabelError of a shape marked "skip" in the labels file, after removing its earlier import."""
    removed = "; its earlier import was removed" if drop_earlier_import(folder) else ""
    return LabelError(f'marked "skip" in the labels file{removed}')


def mesh_inputs(paths: list[str | Path]) -> list[tuple[str, Path]]:
    """[(shape name, file)] for files and folders (searched recursively) of mesh files, in order; a name is the
    file's stem, or, where stems repeat, its path below the folder given (more/chair.obj: more_chair). TmnetError
    naming a path that does not exist."""
    found: list[tuple[Path, Path]] = []  # (file, its path relative to what was given)
    for path in map(Path, paths):
        if path.is_dir():
            files = sorted(p for p in path.rglob("*") if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
            found += [(f, f.relative_to(path)) for f in files]
        elif path.is_file():
            found.append((path, Path(path.name)))
        else:
            raise TmnetError(f"{path}: does not exist")
    stems: dict[str, int] = {}
    for f, _ in found:
        stems[f.stem] = stems.get(f.stem, 0) + 1
    out, seen = [], set()
    for f, relative in found:
        words = [f.stem] if stems[f.stem] == 1 else [*relative.parent.parts, f.stem]
        name = re.sub(r"[^A-Za-z0-9_.-]+", "_", "_".join(words)).strip("_.") or "shape"
        while name in seen:
            name += "_"
        seen.add(name)
        out.append((name, f))
    return out


def label_model_file(path: Path, category: str, corrections=None, height_m=None, rotation=None) -> Named:
    """Load a model file, rotate it (rotation (3, 3), catalog or --up/--front), bring it to the metric frame
    (height_m metres, the category's default when None) and label it (`name_model`); LabelError when its
    parts cannot be named, InvalidMeshError when it cannot be read."""
    pieces = list(load_textured_shape(path, SPLIT).values())
    groups = None
    if names_groups(corrections):
        groups = load_textured(path, split_objects=True)
    rotation = np.eye(3) if rotation is None else rotation
    meshes = [transformed(m, rotation) for m in pieces + [g for _, g in groups or []]]
    meshes = to_metric_frame(meshes, height_m or DEFAULT_HEIGHT_M[category])
    if groups is not None:
        groups = [(g, m) for (g, _), m in zip(groups, meshes[len(pieces) :])]
    return name_model(meshes[: len(pieces)], groups, category, corrections)


def import_meshes(
    paths: list[str | Path],
    category: str,
    out: str | Path,
    corrections: dict[str, dict[str, str] | str] | None = None,
    height_m: float | None = None,
    up: str = "y",
    front: str = "+z",
    progress=None,
    review: bool = False,
) -> dict:
    """Import mesh files and folders of them (module docstring); returns the report {"imported": [...],
    "skipped": [{"name", "file", "reason"}]}, also written to OUT/import_mesh_<category>.json. corrections:
    `read_corrections` of a labels file, keyed by shape name; height_m: every
    model's height in metres (the category's default when None); up, front: the files' axes (`orientation`);
    review: write review images and OUT/review.html (data/review.py)."""
    if category not in DEFAULT_HEIGHT_M:
        raise TmnetError(f"import-mesh names chair and table parts, not {category!r}")
    out = Path(out)
    rotation = orientation(up, front)
    corrections = corrections or {}
    inputs = mesh_inputs(paths)
    imported, skipped = [], []
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out, "raw data folder"):
        try:
            for name, path in inputs:
                fix = corrections.get(name)
                try:
                    if fix == "skip":
                        raise skip_marked(out / name)
                    named = label_model_file(path, category, fix, height_m, rotation)
                    source = {"file": str(path.resolve()), "sha256": file_digest(path), "name": name}
                    write_shape(out / name, named, category, source, review)
                    imported.append({"name": name, "file": str(path), "folder": name})
                except TmnetError as exc:
                    skipped.append({"name": name, "file": str(path), "reason": str(exc)})
                except Exception as exc:  # one unreadable or odd file must not stop the others
                    skipped.append({"name": name, "file": str(path), "reason": exception_line(exc)})
                if progress is not None:
                    progress(name)
        finally:
            report = {"category": category, "imported": imported, "skipped": skipped}
            atomic_write_json(out / f"import_mesh_{category}.json", report)
        if review:
            write_review_page(out, category)
    return report
