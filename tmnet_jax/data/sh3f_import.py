"""`tmnet data import-sh3f`: chairs and tables of a Sweet Home 3D library as raw shape folders.

Each selected model is split into pieces (connected components, small ones
merged) and the pieces are named by geometric rules (y up, +z front):

chair
  seat   the largest roughly horizontal slab near mid-height
  back   the pieces above the seat at its rear (a slatted back is several pieces)
  legs   pieces below the seat, in the four quadrants around the seat's center
         (leg_ver_1 front-left, 2 front-right, 3 back-left, 4 back-right)
  arms   pieces above the seat at its sides, in front of the back (hand_1 left, hand_2 right)
table
  surface  the horizontal slab at the top (with any other pieces at that height)
  legs     the pieces below it, left (x < center) and right, numbered front to back

Every model is brought to one frame before labelling: uniformly scaled to the
catalog's height in metres (Sweet Home 3D models come in arbitrary units,
usually centimetres; DEFAULT_HEIGHT_M when the catalog has no height),
centred in x and z, standing on y = 0. The procedural data use the same frame,
and the ACAP scale features depend on it.

Pieces no rule claims (stretchers, aprons, screws) join the nearest named
part, so nothing of the model is lost. A model without a seat and back
(chairs) or a top (tables) is skipped with the reason. Each shape folder keeps
the model's name, creator and license (source.json) and the labelling
(labels.json).

One bad model never stops the others: a model whose catalog values are
malformed (rotation, height, escapes), whose model path is not in the archive,
whose entries collide or exceed the ArchiveLimits (sh3f.py), or that cannot be
labelled is skipped and listed with its reason in the report
(OUT/import_<library>_<category>.json), which is written even when the library
cannot be read at all.
"""

from __future__ import annotations

import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tmnet_jax.data.sh3f import (
    DEFAULT_LIMITS,
    ArchiveError,
    ArchiveLimits,
    CatalogEntry,
    ExtractionBudget,
    extract_folder,
    member_folder,
    model_member,
    model_slug,
    open_library,
    read_catalog,
)
from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_folder, atomic_write_json
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.mesh_io import exception_line
from tmnet_jax.geometry.parts import SplitConfig
from tmnet_jax.geometry.textured import TexturedMesh, concatenate

# Stools and benches have no back, the seed part of a TM-NET chair: they are not imported as chairs.
CHAIR_NAMES = re.compile(r"\b(chair|armchair|seat)\b", re.IGNORECASE)
TABLE_NAMES = re.compile(r"\btable\b", re.IGNORECASE)
NOT_FURNITURE = re.compile(
    r"wheel|fan|tennis|tablet|football|pool|changing|dressing|bedside|workbench|high chair|baby|deck|beach",
    re.IGNORECASE,
)


# metres, for a catalog entry without a height
DEFAULT_HEIGHT_M = {"chair": 0.9, "table": 0.75}


class LabelError(TmnetError, ValueError):
    """The parts of a model could not be named by the rules."""


@dataclass(frozen=True)
class Piece:
    """Bounding-box descriptors of one piece (world units, y up)."""

    index: int
    lo: np.ndarray
    hi: np.ndarray
    area: float

    @property
    def center(self) -> np.ndarray:
        return 0.5 * (self.lo + self.hi)

    @property
    def extent(self) -> np.ndarray:
        return self.hi - self.lo

    @property
    def side_fill(self) -> float:
        """Surface area over twice the area of its bounding box's side (y-z) face: ~1 for a
        solid side panel, much less for an open frame of legs and rails."""
        return self.area / max(2.0 * self.extent[1] * self.extent[2], 1e-12)


def _pieces(meshes: list[TexturedMesh]) -> list[Piece]:
    out = []
    for k, m in enumerate(meshes):
        tri = m.vertices[m.faces]
        area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
        out.append(Piece(k, m.vertices.min(0), m.vertices.max(0), area))
    return out


def _nearest_named(piece: Piece, named: dict[str, list[Piece]]) -> str:
    def distance(p: Piece, q: Piece) -> float:  # gap between bounding boxes (0 when they overlap)
        return float(np.linalg.norm(np.maximum(0.0, np.maximum(p.lo - q.hi, q.lo - p.hi))))

    return min(named, key=lambda name: min(distance(piece, q) for q in named[name]))


def label_chair(pieces: list[Piece]) -> dict[str, list[int]]:
    """{part name: piece indices} of a chair; LabelError when there is no seat or back."""
    lo = np.min([p.lo for p in pieces], 0)
    hi = np.max([p.hi for p in pieces], 0)
    height = hi[1] - lo[1]
    seats = [
        p
        for p in pieces
        if p.extent[1] < 0.6 * max(p.extent[0], p.extent[2]) and 0.15 * height < p.center[1] - lo[1] < 0.7 * height
    ]
    if not seats:
        raise LabelError("no seat: no roughly horizontal slab near mid-height")
    seat = max(seats, key=lambda p: p.extent[0] * p.extent[2])
    if seat.extent[0] < 0.4 * (hi[0] - lo[0]) or seat.extent[2] < 0.3 * (hi[2] - lo[2]):
        raise LabelError(
            "no seat: the largest horizontal slab is too small to be the seat (seat and back may be one piece)"
        )
    named: dict[str, list[Piece]] = {"seat": [seat]}
    sc, s_hi = seat.center, seat.hi
    half_w = 0.5 * max(seat.extent[0], 1e-9)
    rest = [p for p in pieces if p is not seat]
    back = [
        p
        for p in rest
        if p.center[1] > s_hi[1] and p.center[2] < sc[2] - 0.1 * seat.extent[2] and p.extent[1] > 0.5 * p.extent[2]
    ]
    if not back:
        raise LabelError("no back: nothing stands above the rear of the seat")
    if max(p.hi[0] for p in back) - min(p.lo[0] for p in back) < 0.4 * seat.extent[0]:
        raise LabelError("no back: what stands behind the seat is too narrow to be a back")
    named["back"] = back
    back_front = max(p.hi[2] for p in back)
    floor = lo[1] + 0.1 * height
    # arms rise above the seat at its sides; one that reaches the floor must be a solid side panel
    # (as deep as half the seat), else it is a leg frame that continues up into an arm rest
    arms = [
        p
        for p in rest
        if p not in back
        and p.hi[1] > s_hi[1] + 0.02 * height
        and abs(p.center[0] - sc[0]) > 0.55 * half_w
        and (
            p.lo[1] > floor
            and p.center[2] > back_front - 0.05 * seat.extent[2]
            or p.extent[2] > 0.5 * seat.extent[2]
            and p.side_fill > 0.6
        )
    ]
    for name, side in (("hand_1", -1.0), ("hand_2", 1.0)):
        chosen = [p for p in arms if np.sign(p.center[0] - sc[0]) == side]
        if chosen:
            named[name] = chosen
    taken = {id(p) for group in named.values() for p in group}
    # legs: what stands below the seat and reaches down towards the floor (a pedestal or star base too)
    legs = [p for p in rest if id(p) not in taken and p.center[1] < s_hi[1] and p.lo[1] < floor]
    quadrant = {(-1.0, 1.0): "leg_ver_1", (1.0, 1.0): "leg_ver_2", (-1.0, -1.0): "leg_ver_3", (1.0, -1.0): "leg_ver_4"}
    for p in legs:
        offset = p.center - sc
        if abs(offset[0]) < 0.25 * half_w and abs(offset[2]) < 0.25 * half_w:
            named.setdefault("leg_ver_1", []).append(p)  # a central pedestal
            continue
        key = (np.sign(offset[0]) or -1.0, np.sign(offset[2]) or 1.0)
        named.setdefault(quadrant[key], []).append(p)
    if not any(name.startswith("leg") for name in named):
        raise LabelError("no legs: nothing below the seat reaches the floor as a separate piece")
    taken = {id(p) for group in named.values() for p in group}
    for p in rest:
        if id(p) not in taken:
            named[_nearest_named(p, named)].append(p)
    return {name: [p.index for p in group] for name, group in named.items()}


def label_table(pieces: list[Piece]) -> dict[str, list[int]]:
    """{part name: piece indices} of a table; LabelError when there is no top."""
    lo = np.min([p.lo for p in pieces], 0)
    hi = np.max([p.hi for p in pieces], 0)
    height = hi[1] - lo[1]
    tops = [p for p in pieces if p.hi[1] > hi[1] - 0.15 * height and p.extent[1] < 0.5 * max(p.extent[0], p.extent[2])]
    if not tops:
        raise LabelError("no surface: no horizontal slab at the top")
    top = max(tops, key=lambda p: p.extent[0] * p.extent[2])
    surface = [top] + [p for p in tops if p is not top and p.lo[1] > top.lo[1] - 0.05 * height]
    named: dict[str, list[Piece]] = {"surface": surface}
    tc = top.center
    rest = [p for p in pieces if p not in surface]
    legs = [p for p in rest if p.center[1] < top.lo[1] and p.extent[1] > 0.4 * (top.lo[1] - lo[1])]
    for side, prefix in ((-1.0, "left_leg"), (1.0, "right_leg")):
        group = sorted([p for p in legs if (np.sign(p.center[0] - tc[0]) or -1.0) == side], key=lambda p: -p.center[2])
        if len(group) > 4:  # more than four pieces on a side: keep the four largest as legs
            group = sorted(sorted(group, key=lambda p: -p.area)[:4], key=lambda p: -p.center[2])
        for k, p in enumerate(group, start=1):
            named[f"{prefix}{k}"] = [p]
    if len(named) == 1:
        raise LabelError("no legs: nothing below the top is a separate piece (top and legs may be one piece)")
    taken = {id(p) for group in named.values() for p in group}
    for p in rest:
        if id(p) not in taken:
            named[_nearest_named(p, named)].append(p)
    return {name: [p.index for p in group] for name, group in named.items()}


def select_entries(entries: list[CatalogEntry], category: str) -> list[CatalogEntry]:
    """The catalog entries that are chairs (chairs, armchairs, stools) or tables, by name."""
    pattern = CHAIR_NAMES if category == "chair" else TABLE_NAMES
    other = TABLE_NAMES if category == "chair" else CHAIR_NAMES
    return [
        e for e in entries if pattern.search(e.name) and not other.search(e.name) and not NOT_FURNITURE.search(e.name)
    ]


def _rotated(mesh: TexturedMesh, rotation: str) -> TexturedMesh:
    """Apply a catalog `modelRotation` (row-major 3x3) to a mesh's vertices."""
    values = [float(x) for x in rotation.split()]
    if len(values) != 9:
        raise TmnetError(f"modelRotation must hold 9 numbers, got {rotation!r}")
    matrix = np.array(values).reshape(3, 3)
    return TexturedMesh(
        mesh.vertices @ matrix.T,
        mesh.faces,
        mesh.materials,
        mesh.face_material,
        mesh.uv,
        mesh.vertex_colors,
        mesh.source,
    )


def to_metric_frame(meshes: list[TexturedMesh], height_m: float) -> list[TexturedMesh]:
    """Scale meshes together (uniformly) to a bounding-box height of height_m, centred in x and z, min y = 0."""
    vertices = np.concatenate([m.vertices for m in meshes])
    lo, hi = vertices.min(0), vertices.max(0)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):  # a huge modelRotation overflows
        raise LabelError("the model's vertices are not finite after its modelRotation")
    if hi[1] - lo[1] <= 0:
        raise LabelError("the model has no height (all vertices at one y)")
    scale = height_m / (hi[1] - lo[1])
    if not (np.isfinite(scale) and scale > 0):
        raise LabelError(f"the model's height {hi[1] - lo[1]:g} cannot be scaled to {height_m:g} m")
    origin = np.array([0.5 * (lo[0] + hi[0]), lo[1], 0.5 * (lo[2] + hi[2])])
    return [
        TexturedMesh(
            (m.vertices - origin) * scale, m.faces, m.materials, m.face_material, m.uv, m.vertex_colors, m.source
        )
        for m in meshes
    ]


def import_model(
    archive: zipfile.ZipFile,
    entry: CatalogEntry,
    category: str,
    out: Path,
    library_name: str,
    budget: ExtractionBudget | None = None,
) -> Path:
    """Extract, split, label and write one model as OUT/<slug>/ (atomically); LabelError when unlabelled,
    ArchiveError for malformed catalog values, a model path the archive lacks, or entries that collide or
    exceed the limits of `budget` (ArchiveLimits defaults when None)."""
    if entry.problems:
        raise ArchiveError(f"{library_name}: catalog entry #{entry.index}: {'; '.join(entry.problems)}")
    member = model_member(archive, entry)
    slug = model_slug(Path(library_name).stem, entry)
    with tempfile.TemporaryDirectory(prefix=".import-", dir=out) as scratch:
        model_dir = Path(scratch) / "model"
        folder, model_name = member_folder(member)
        extract_folder(archive, folder, model_dir, budget=budget)
        pieces_meshes = list(load_textured_shape(model_dir / model_name, SplitConfig(max_parts=24)).values())
        if entry.model_rotation:
            pieces_meshes = [_rotated(m, entry.model_rotation) for m in pieces_meshes]
        height_m = entry.height / 100.0 if entry.height else DEFAULT_HEIGHT_M[category]
        pieces_meshes = to_metric_frame(pieces_meshes, height_m)
        pieces = _pieces(pieces_meshes)
        labels = label_chair(pieces) if category == "chair" else label_table(pieces)
        final = out / slug
        with atomic_folder(final) as shape_dir:
            for part, indices in labels.items():
                group = [pieces_meshes[i] for i in indices]
                export_obj(
                    {part: concatenate(group, source=part) if len(group) > 1 else group[0]}, shape_dir, stem=part
                )
            atomic_write_json(
                shape_dir / "source.json",
                {
                    "library": library_name,
                    "index": entry.index,
                    "id": entry.id,
                    "name": entry.name,
                    "catalog_category": entry.category,
                    "model": entry.model,
                    "creator": entry.creator,
                    "license": entry.license,
                    "tags": entry.tags,
                },
            )
            atomic_write_json(shape_dir / "labels.json", {"category": category, "pieces": len(pieces), "parts": labels})
    return final


def import_sh3f(
    library: str | Path, category: str, out: str | Path, progress=None, limits: ArchiveLimits = DEFAULT_LIMITS
) -> dict:
    """Import a library's chairs or tables into a raw data set; returns {"imported": [...], "skipped": [...],
    "error": None}. A bad model is skipped with its reason; `limits` caps what the library may write.

    The report OUT/import_<library>_<category>.json is always written; when the library itself cannot be read
    (not a zip, no catalog) its "error" says why and the ArchiveError is raised after writing it.
    """
    library, out = Path(library), Path(out)
    if category not in ("chair", "table"):
        raise TmnetError(f"import-sh3f names chair and table parts, not {category!r}")
    with FolderLock(out, "raw data folder"):  # a second import or synth into OUT is refused meanwhile
        return _import_library(library, category, out, progress, limits)


def _import_library(library: Path, category: str, out: Path, progress, limits: ArchiveLimits) -> dict:
    imported, skipped, error = [], [], None
    try:
        entries = select_entries(read_catalog(library), category)
        budget = ExtractionBudget(limits)
        with open_library(library) as archive:
            for entry in entries:
                try:
                    folder = import_model(archive, entry, category, out, library.name, budget)
                    imported.append({"name": entry.name, "folder": folder.name})
                except TmnetError as exc:
                    skipped.append({"name": entry.name, "index": entry.index, "reason": str(exc)})
                except Exception as exc:  # an unexpected failure of one model must not stop the library
                    skipped.append({"name": entry.name, "index": entry.index, "reason": exception_line(exc)})
                if progress is not None:
                    progress(entry.name)
    except TmnetError as exc:
        error = str(exc)
        raise
    except BaseException as exc:  # interrupted, or the output folder failed: the report says so
        error = f"stopped early ({exception_line(exc)})"
        raise
    finally:
        report = {
            "library": str(library),
            "category": category,
            "imported": imported,
            "skipped": skipped,
            "error": error,
        }
        atomic_write_json(out / f"import_{library.stem}_{category}.json", report)
    return report
