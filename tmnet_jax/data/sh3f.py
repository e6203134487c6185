"""Sweet Home 3D furniture libraries (`.sh3f`): zip archives of OBJ + MTL + images
with a `PluginFurnitureCatalog.properties` index (name, category, model path,
creator per model; the library's license).

Extraction is safe: entries with absolute paths, drive letters or `..` are
refused, so nothing is ever written outside the target folder.
"""

from __future__ import annotations

import math
import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Callable

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json

CATALOG = "PluginFurnitureCatalog.properties"


class ArchiveError(TmnetError, ValueError):
    """A library archive that cannot be read or holds an unsafe entry."""


def parse_properties(text: str) -> dict[str, str]:
    """Parse Java .properties text (comments, line continuations, unicode escapes)."""
    out: dict[str, str] = {}
    logical: list[str] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.lstrip() if not pending else raw.lstrip()
        if not pending and (not line or line[0] in "#!"):
            continue
        backslashes = len(line) - len(line.rstrip("\\"))
        if backslashes % 2 == 1:
            pending += line[:-1]
            continue
        logical.append(pending + line)
        pending = ""
    if pending:
        logical.append(pending)
    for line in logical:
        match = re.match(r"((?:\\.|[^=:\s\\])+)\s*[=:\s]\s*(.*)$", line)
        if not match:
            out[_unescape(line.strip())] = ""
            continue
        out[_unescape(match.group(1))] = _unescape(match.group(2))
    return out


def _unescape(s: str) -> str:
    def repl(m: re.Match) -> str:
        esc = m.group(1)
        if esc.startswith("u"):
            return chr(int(esc[1:], 16))
        return {"t": "\t", "n": "\n", "r": "\r", "f": "\f"}.get(esc, esc)

    return re.sub(r"\\(u[0-9a-fA-F]{4}|.)", repl, s)


@dataclass(frozen=True)
class CatalogEntry:
    """One model of a library: catalog index, id, name, category, model path inside the archive,
    creator, license, tags, `model_rotation` (9 numbers of a row-major 3x3 matrix, or "") and
    `height`, the catalog's height in centimetres (None when missing or not a positive number)."""

    index: int
    id: str
    name: str
    category: str
    model: str
    creator: str
    license: str
    tags: str
    model_rotation: str = ""
    height: float | None = None

    @property
    def folder(self) -> str:
        """The archive folder holding the model's files."""
        return str(PurePosixPath(self.model.lstrip("/")).parent)


def _positive(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) and value > 0 else None


def read_catalog(library: str | Path) -> list[CatalogEntry]:
    """The models of a `.sh3f` library; raises ArchiveError for a missing or broken archive."""
    library = Path(library)
    try:
        with zipfile.ZipFile(library) as archive:
            text = archive.read(CATALOG).decode("utf-8", errors="replace")
    except FileNotFoundError:
        raise ArchiveError(f"{library}: file does not exist") from None
    except KeyError:
        raise ArchiveError(f"{library}: no {CATALOG} in the archive (not a Sweet Home 3D furniture library)") from None
    except zipfile.BadZipFile as exc:
        raise ArchiveError(f"{library}: not a zip archive ({exc})") from None
    props = parse_properties(text)
    license_text = props.get("license", "")
    indices = sorted(
        {int(k.split("#", 1)[1]) for k in props if k.startswith("model#") and k.split("#", 1)[1].isdigit()}
    )
    entries = []
    for i in indices:
        get = lambda key, i=i: props.get(f"{key}#{i}", "")  # noqa: E731
        entries.append(
            CatalogEntry(
                i,
                get("id"),
                get("name"),
                get("category"),
                get("model"),
                get("creator"),
                license_text,
                get("tags"),
                get("modelRotation"),
                _positive(get("height")),
            )
        )
    return entries


def safe_member_path(name: str, target: Path) -> Path:
    """Where an archive entry would be written under `target`; ArchiveError if it would land outside."""
    if name.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", name):
        raise ArchiveError(f"archive entry {name!r} has an absolute path; refused")
    parts = PurePosixPath(name.replace("\\", "/")).parts
    if ".." in parts:
        raise ArchiveError(f"archive entry {name!r} contains '..'; refused")
    dest = (target / Path(*parts)).resolve() if parts else target.resolve()
    root = target.resolve()
    if dest != root and root not in dest.parents:
        raise ArchiveError(f"archive entry {name!r} would be written outside {target}; refused")
    return dest


def extract_folder(archive: zipfile.ZipFile, folder: str, target: Path) -> list[Path]:
    """Extract every entry under `folder` of an open archive into `target` (flattened to the folder's files)."""
    prefix = folder.rstrip("/") + "/"
    written = []
    for info in archive.infolist():
        if info.is_dir() or not info.filename.lstrip("/").startswith(prefix):
            continue
        relative = info.filename.lstrip("/")[len(prefix) :]
        safe_member_path(info.filename, target)  # refuse unsafe names before anything else
        dest = safe_member_path(relative, target)
        dest.parent.mkdir(parents=True, exist_ok=True)
        with archive.open(info) as src, open(dest, "wb") as dst:
            shutil.copyfileobj(src, dst)
        written.append(dest)
    return written


def extract_models(
    library: str | Path, out: str | Path, select: Callable[[CatalogEntry], bool] = lambda e: True
) -> list[tuple[CatalogEntry, Path]]:
    """Extract the selected models into OUT/<slug>/ (model files + `source.json` with name, creator, license)."""
    library, out = Path(library), Path(out)
    made = []
    with zipfile.ZipFile(library) as archive:
        for entry in read_catalog(library):
            if not select(entry):
                continue
            slug = re.sub(r"[^a-z0-9]+", "_", f"{library.stem}_{entry.index:03d}_{entry.name}".lower()).strip("_")
            target = out / slug
            extract_folder(archive, entry.folder, target)
            atomic_write_json(
                target / "source.json",
                {
                    "library": library.name,
                    "index": entry.index,
                    "id": entry.id,
                    "name": entry.name,
                    "category": entry.category,
                    "model": entry.model,
                    "creator": entry.creator,
                    "license": entry.license,
                    "tags": entry.tags,
                },
            )
            made.append((entry, target))
    return made
