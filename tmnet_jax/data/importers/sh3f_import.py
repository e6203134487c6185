"""`tmnet data import-sh3f`: chairs and tables of a Sweet Home 3D library as raw shape folders.

Each selected model is brought to the metric frame (uniformly scaled to the
catalog's height in metres, since Sweet Home 3D models come in arbitrary units,
usually centimetres; the category's default height when the catalog has none;
centred in x and z, standing on y = 0: the frame of the procedural data, on
which the ACAP scale features depend), after the catalog's modelRotation.
Its pieces are then segmented and named as any imported mesh is
(data/labelling.py, data/mesh_import.py), a labels file's corrections
(keyed by the shape's folder name) winning over the rules. Each shape folder
keeps the model's name, creator and license (source.json) and the labelling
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
from pathlib import Path

import numpy as np

from tmnet_jax.data.importers.mesh_import import label_model_file, skip_marked, write_shape
from tmnet_jax.data.importers.review import write_review_page
from tmnet_jax.data.importers.sh3f import (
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
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_write_json
from tmnet_jax.geometry.mesh_io import exception_line

# Stools and benches have no back, the seed part of a TM-NET chair: they are not imported as chairs.
CHAIR_NAMES = re.compile(r"\b(chair|armchair|seat)\b", re.IGNORECASE)
TABLE_NAMES = re.compile(r"\btable\b", re.IGNORECASE)
NOT_FURNITURE = re.compile(
    r"wheel|fan|tennis|tablet|football|pool|changing|dressing|bedside|workbench|high chair|baby|deck|beach",
    re.IGNORECASE,
)


def _rotation(text: str) -> np.ndarray:
    """A catalog `modelRotation` (row-major 3x3) as a matrix."""
    values = [float(x) for x in text.split()]
    if len(values) != 9:
        raise TmnetError(f"modelRotation must hold 9 numbers, got {text!r}")
    return np.array(values).reshape(3, 3)


def select_entries(entries: list[CatalogEntry], category: str) -> list[CatalogEntry]:
    """The catalog entries that are chairs (chairs, armchairs, stools) or tables, by name."""
    pattern = CHAIR_NAMES if category == "chair" else TABLE_NAMES
    other = TABLE_NAMES if category == "chair" else CHAIR_NAMES
    return [
        e for e in entries if pattern.search(e.name) and not other.search(e.name) and not NOT_FURNITURE.search(e.name)
    ]


def import_model(
    archive: zipfile.ZipFile,
    entry: CatalogEntry,
    category: str,
    out: Path,
    library_name: str,
    budget: ExtractionBudget | None = None,
    corrections: dict[str, dict[str, str] | str] | None = None,
    review: bool = False,
) -> Path:
    """Extract, split, label and write one model as OUT/<slug>/ (atomically); LabelError when unlabelled or
    marked "skip" in `corrections` (read_corrections), ArchiveError for malformed catalog values, a model path
    the archive lacks, or entries that collide or exceed the limits of `budget` (ArchiveLimits defaults)."""
    if entry.problems:
        raise ArchiveError(f"{library_name}: catalog entry #{entry.index}: {'; '.join(entry.problems)}")
    member = model_member(archive, entry)
    slug = model_slug(Path(library_name).stem, entry)
    fix = (corrections or {}).get(slug)
    if fix == "skip":
        raise skip_marked(out / slug)
    with tempfile.TemporaryDirectory(prefix=".import-", dir=out) as scratch:
        model_dir = Path(scratch) / "model"
        folder, model_name = member_folder(member)
        extract_folder(archive, folder, model_dir, budget=budget)
        rotation = _rotation(entry.model_rotation) if entry.model_rotation else None
        height_m = entry.height / 100.0 if entry.height else None
        named = label_model_file(model_dir / model_name, category, fix, height_m, rotation)
        source = {
            "library": library_name,
            "index": entry.index,
            "id": entry.id,
            "name": entry.name,
            "catalog_category": entry.category,
            "model": entry.model,
            "creator": entry.creator,
            "license": entry.license,
            "tags": entry.tags,
        }
        final = write_shape(out / slug, named, category, source, review)
    return final


def import_sh3f(
    library: str | Path,
    category: str,
    out: str | Path,
    progress=None,
    limits: ArchiveLimits = DEFAULT_LIMITS,
    corrections: dict[str, dict[str, str] | str] | None = None,
    review: bool = False,
) -> dict:
    """Import a library's chairs or tables into a raw data set; returns {"imported": [...], "skipped": [...],
    "error": None}. A bad model is skipped with its reason; `limits` caps what the library may write;
    `corrections` (read_corrections of a labels file) win over the rules; `review` writes review images and
    OUT/review.html (data/review.py).

    The report OUT/import_<library>_<category>.json is always written; when the library itself cannot be read
    (not a zip, no catalog) its "error" says why and the ArchiveError is raised after writing it.
    """
    library, out = Path(library), Path(out)
    if category not in ("chair", "table"):
        raise TmnetError(f"import-sh3f names chair and table parts, not {category!r}")
    with FolderLock(out, "raw data folder"):  # a second import or synth into OUT is refused meanwhile
        report = _import_library(library, category, out, progress, limits, corrections, review)
        if review:
            write_review_page(out, category)
        return report


def _import_library(library: Path, category: str, out: Path, progress, limits, corrections, review) -> dict:
    imported, skipped, error = [], [], None
    try:
        entries = select_entries(read_catalog(library), category)
        budget = ExtractionBudget(limits)
        with open_library(library) as archive:
            for entry in entries:
                try:
                    folder = import_model(archive, entry, category, out, library.name, budget, corrections, review)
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
