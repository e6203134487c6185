"""Sweet Home 3D furniture libraries (`.sh3f`): zip archives of OBJ + MTL + images
with a `PluginFurnitureCatalog.properties` index (name, category, model path,
creator per model; the library's license).

Extraction is safe: entries with absolute paths, drive letters or `..` are
refused, so nothing is ever written outside the target folder; two entries that
would land on one file (names differing only in case or slash style) are refused;
and what a library may write is capped (ArchiveLimits), on the zip headers before
anything is written and again on the bytes actually decompressed.

A model's MTL may name textures in other folders of the archive
(`../common/wood.jpg`): those are extracted too, into the model's folder under
their file name, through the same checks and caps, and the extracted MTL's
reference is cut to that file name, so that loading the model never reads
outside its folder; a reference that climbs above the archive root is not
followed but warned about.
"""

from __future__ import annotations

import hashlib
import io
import lzma
import math
import posixpath
import re
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO, Callable
from warnings import warn

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_folder, atomic_write_json
from tmnet_jax.geometry.mesh_io import exception_line
from tmnet_jax.geometry.textured_io import (
    TextureWarning,
    mtl_texture_references,
    rewrite_mtl_textures,
    texture_file_name,
)

CATALOG = "PluginFurnitureCatalog.properties"

MiB = 1 << 20

# A catalog is a few hundred KB of text; anything past this is not one.
MAX_CATALOG_BYTES = 32 * MiB

# An MTL is a few KB of text; one past this is refused (its texture references must be read to be made safe).
MAX_MTL_SCAN_BYTES = 32 * MiB

# A Windows drive at the start of a path (C:\\tex\\x.jpg).
_DRIVE = re.compile(r"^[A-Za-z]:")

# Entries smaller than this are exempt from the ratio cap: a small file of repeated lines (an MTL) can compress
# far past 200:1 and can do no harm.
RATIO_EXEMPT_BYTES = 1 * MiB

# Longest folder name a model gets (file systems allow 255 bytes; this leaves room for temporary prefixes).
MAX_SLUG = 96

# What zipfile and its decompressors raise on broken or hostile archives.
_ZIP_ERRORS = (
    zipfile.BadZipFile,
    zipfile.LargeZipFile,
    zlib.error,
    lzma.LZMAError,
    EOFError,
    NotImplementedError,  # an unsupported compression method
    RuntimeError,  # an encrypted entry
    ValueError,
    struct.error,
    OSError,  # bz2 reports broken data as OSError
)


class ArchiveError(TmnetError, ValueError):
    """A library archive that cannot be read or holds an unsafe entry."""


@dataclass(frozen=True)
class ArchiveLimits:
    """Caps on what extracting `.sh3f` libraries may write, in bytes (ratio: uncompressed over compressed size).

    max_entry_bytes    one entry, uncompressed (default 512 MiB)
    max_model_bytes    all entries one model extracts (default 1 GiB)
    max_library_bytes  all models of one library together (default 2 GiB)
    max_ratio          one entry's compression ratio (default 200; entries under 1 MiB are exempt)

    Why these defaults: a Sweet Home 3D model is an OBJ of at most a few hundred thousand triangles (tens of
    MB of text) plus JPEG / PNG textures, so a real library is far below every cap, while a zip bomb (1 MB
    that expands to 1 GB) is stopped before it fills the disk. OBJ text deflates 3 to 10 times and images
    hardly at all; deflate's best is about 1030:1 (a run of one byte), so a ratio over 200 means padding or a
    bomb. Every cap is checked on the zip headers (ZipInfo.file_size / compress_size) before anything is
    written, and again while decompressing, since headers can lie.
    """

    max_entry_bytes: int = 512 * MiB
    max_model_bytes: int = 1024 * MiB
    max_library_bytes: int = 2048 * MiB
    max_ratio: float = 200.0

    def __post_init__(self):
        for name in ("max_entry_bytes", "max_model_bytes", "max_library_bytes", "max_ratio"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise TmnetError(f"archive limit {name} must be a positive number, got {value!r}")


DEFAULT_LIMITS = ArchiveLimits()


class ExtractionBudget:
    """The bytes one library has written so far, against its ArchiveLimits.max_library_bytes; share one
    budget between the extract_folder calls of one library."""

    def __init__(self, limits: ArchiveLimits = DEFAULT_LIMITS):
        self.limits = limits
        self.used = 0


def _size(n: float) -> str:
    """A byte count for messages: 512 B, 1.5 KiB, 200.0 MiB, 2.0 GiB."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} B"


_ESCAPE = re.compile(r"\\(u[0-9a-fA-F]{4}|u|.)", re.DOTALL)


def _unescape(s: str, problems: list[str] | None = None) -> str:
    """Java .properties escapes decoded; a malformed `\\uXXXX` stays as written and is noted in `problems`."""

    def repl(m: re.Match) -> str:
        esc = m.group(1)
        if esc == "u":  # `\u` not followed by four hex digits: Java refuses the file ("Malformed \uxxxx encoding")
            if problems is not None:
                problems.append(f"malformed unicode escape {s[m.start() : m.start() + 6]!r}")
            return m.group(0)
        if esc.startswith("u"):
            return chr(int(esc[1:], 16))
        return {"t": "\t", "n": "\n", "r": "\r", "f": "\f"}.get(esc, esc)

    out = _ESCAPE.sub(repl, s)
    if any("\ud800" <= c <= "\udfff" for c in out):
        # UTF-16 surrogate pairs (\uD83D\uDE00) are one character; a lone surrogate is not text
        fixed = out.encode("utf-16-le", "surrogatepass").decode("utf-16-le", "replace")
        if fixed.count("\ufffd") > out.count("\ufffd") and problems is not None:
            problems.append("unpaired UTF-16 surrogate escape")
        out = fixed
    return out


def _parse(text: str) -> tuple[dict[str, str], dict[str, list[str]]]:
    """({key: value}, {key: [problems]}) of Java .properties text."""
    out: dict[str, str] = {}
    problems: dict[str, list[str]] = {}
    logical: list[str] = []
    pending = ""
    for raw in text.splitlines():
        line = raw.lstrip()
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
        found: list[str] = []
        match = re.match(r"((?:\\.|[^=:\s\\])+)\s*[=:\s]\s*(.*)$", line, re.DOTALL)
        if not match:
            key, value = _unescape(line.strip(), found), ""
        else:
            key, value = _unescape(match.group(1), found), _unescape(match.group(2), found)
        out[key] = value
        if found:
            problems[key] = found
        else:
            problems.pop(key, None)
    return out, problems


def parse_properties(text: str) -> dict[str, str]:
    """Parse Java .properties text (comments, line continuations, unicode escapes); a malformed `\\uXXXX`
    escape is kept as written (read_catalog skips the model whose entry holds one)."""
    return _parse(text)[0]


@dataclass(frozen=True)
class CatalogEntry:
    """One model of a library: catalog index, id, name, category, model path inside the archive,
    creator, license, tags, `model_rotation` (9 numbers of a row-major 3x3 matrix, or "") and
    `height`, the catalog's height in centimetres (None when missing). `problems` lists what is wrong
    with the entry's catalog values (a malformed rotation, height or escape); such a model is skipped."""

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
    problems: tuple[str, ...] = ()

    @property
    def folder(self) -> str:
        """The archive folder holding the model's files."""
        return str(PurePosixPath(self.model.replace("\\", "/").lstrip("/")).parent)


# Heights beyond this many centimetres are not furniture (and 1e300 would overflow the geometry).
MAX_HEIGHT_CM = 1e5


def _height(text: str, key: str, problems: list[str]) -> float | None:
    if not text.strip():
        return None
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= MAX_HEIGHT_CM):
        problems.append(f"{key} {text[:40]!r} is not a height in cm (a number in (0, {MAX_HEIGHT_CM:g}])")
        return None
    return value


def _rotation_problem(text: str, key: str) -> str | None:
    if not text.strip():
        return None
    try:
        values = [float(x) for x in text.split()]
    except ValueError:
        values = []
    if len(values) != 9 or not all(math.isfinite(v) for v in values):
        return f"{key} must be 9 finite numbers (a row-major 3x3 matrix), got {text[:80]!r}"
    return None


def open_library(library: str | Path) -> zipfile.ZipFile:
    """The open archive of a library; ArchiveError naming it when it cannot be opened."""
    try:
        return zipfile.ZipFile(library)
    except FileNotFoundError:
        raise ArchiveError(f"{library}: file does not exist") from None
    except IsADirectoryError:
        raise ArchiveError(f"{library}: is a folder, not a library file") from None
    except zipfile.BadZipFile as exc:
        raise ArchiveError(f"{library}: not a zip archive ({' '.join(str(exc).split())[:200]})") from None
    except _ZIP_ERRORS as exc:
        raise ArchiveError(f"{library}: cannot open the archive ({exception_line(exc)})") from None


def read_catalog(library: str | Path) -> list[CatalogEntry]:
    """The models of a `.sh3f` library; raises ArchiveError for a missing or broken archive or catalog.
    Malformed values of one model are listed in its CatalogEntry.problems, not raised."""
    library = Path(library)
    with open_library(library) as archive:
        try:
            info = archive.getinfo(CATALOG)
        except KeyError:
            raise ArchiveError(
                f"{library}: no {CATALOG} in the archive (not a Sweet Home 3D furniture library)"
            ) from None
        if info.file_size > MAX_CATALOG_BYTES:
            raise ArchiveError(f"{library}: {CATALOG} is {_size(info.file_size)}, over {_size(MAX_CATALOG_BYTES)}")
        data = _read_capped(archive, info, MAX_CATALOG_BYTES, f"{library}: cannot read {CATALOG}")
    if data is None:
        raise ArchiveError(f"{library}: {CATALOG} holds more than {_size(MAX_CATALOG_BYTES)}")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:  # Java writes .properties files in ISO-8859-1 (Sweet Home 3D's own catalog)
        text = data.decode("latin-1")
    props, bad = _parse(text)
    license_text = props.get("license", "")
    indices = sorted({int(m.group(1)) for k in props if (m := re.fullmatch(r"model#([0-9]{1,9})", k))})
    bad_by_index: dict[int, list[str]] = {}
    for key, found in bad.items():  # a malformed escape in a value of model i (`name#i`, ...) skips model i
        if m := re.search(r"#([0-9]{1,9})$", key):
            bad_by_index.setdefault(int(m.group(1)), []).extend(f"{key[:60]}: {p}" for p in found)
    entries = []
    for i in indices:
        get = lambda key, i=i: props.get(f"{key}#{i}", "")  # noqa: E731
        problems = list(bad_by_index.get(i, ()))
        rotation = get("modelRotation")
        if (problem := _rotation_problem(rotation, f"modelRotation#{i}")) is not None:
            problems.append(problem)
        height = _height(get("height"), f"height#{i}", problems)
        if not get("model").strip():
            problems.append(f"model#{i} is empty")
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
                rotation,
                height,
                tuple(problems),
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
    if any(len(part.encode("utf-8", "replace")) > 255 for part in parts):
        raise ArchiveError(f"archive entry {name[:80]!r}... has a file name over 255 bytes; refused")
    dest = (target / Path(*parts)).resolve() if parts else target.resolve()
    root = target.resolve()
    if dest != root and root not in dest.parents:
        raise ArchiveError(f"archive entry {name!r} would be written outside {target}; refused")
    return dest


def model_slug(library_stem: str, entry: CatalogEntry) -> str:
    """The folder name of a model: <library>_<index>_<name>, lower-case ASCII, at most MAX_SLUG characters
    (a long one is cut and ends with a hash of the whole, so distinct models keep distinct folders)."""
    slug = re.sub(r"[^a-z0-9]+", "_", f"{library_stem}_{entry.index:03d}_{entry.name}".lower()).strip("_")
    if len(slug) <= MAX_SLUG:
        return slug or f"model_{entry.index:03d}"
    digest = hashlib.sha1(slug.encode()).hexdigest()[:10]
    return f"{slug[: MAX_SLUG - 11].rstrip('_')}_{digest}"


def _library_name(archive: zipfile.ZipFile) -> str:
    return str(archive.filename) if archive.filename else "<archive>"


def model_member(archive: zipfile.ZipFile, entry: CatalogEntry) -> zipfile.ZipInfo:
    """The archive entry of a catalog model path (matched exactly, else ignoring case); ArchiveError naming the
    library and the path when the archive has no such entry."""
    want = entry.model.replace("\\", "/").lstrip("/")
    infos = [i for i in archive.infolist() if not i.is_dir()]
    for info in infos:
        if info.filename.replace("\\", "/").lstrip("/") == want:
            return info
    for info in infos:
        if info.filename.replace("\\", "/").lstrip("/").casefold() == want.casefold():
            return info
    raise ArchiveError(
        f"{_library_name(archive)}: catalog model path {entry.model[:200]!r} (model#{entry.index}) is not in the "
        "archive"
    )


def member_folder(info: zipfile.ZipInfo) -> tuple[str, str]:
    """(folder, file name) of an archive entry, with `/` separators and no leading slash."""
    path = PurePosixPath(info.filename.replace("\\", "/").lstrip("/"))
    return str(path.parent), path.name


def _check_header(library: str, info: zipfile.ZipInfo, limits: ArchiveLimits) -> None:
    """Refuse an entry whose header already gives a size or ratio over the caps."""
    name, size, packed = info.filename, info.file_size, info.compress_size
    if size > limits.max_entry_bytes:
        raise ArchiveError(
            f"{library}: entry {name!r} is {_size(size)} uncompressed ({_size(packed)} compressed), over the "
            f"{_size(limits.max_entry_bytes)} cap per entry (raise it with --max-entry-mb); refused"
        )
    if size >= RATIO_EXEMPT_BYTES and size > limits.max_ratio * max(packed, 1):
        raise ArchiveError(
            f"{library}: entry {name!r} expands {_size(packed)} to {_size(size)} (ratio {size / max(packed, 1):.0f}),"
            f" over the compression-ratio cap {limits.max_ratio:g} (raise it with --max-ratio); refused as a zip bomb"
        )


def _copy_capped(
    src: BinaryIO,
    dst: BinaryIO,
    library: str,
    info: zipfile.ZipInfo,
    limits: ArchiveLimits,
    model_left: int,
    library_left: int,
) -> int:
    """Copy an entry's decompressed bytes, counting them; ArchiveError as soon as the real size passes the entry's
    header size or any cap (headers can lie). Returns the bytes copied."""
    name, packed = info.filename, max(info.compress_size, 1)
    count = 0
    while chunk := src.read(MiB):
        count += len(chunk)
        if count > info.file_size:
            raise ArchiveError(
                f"{library}: entry {name!r} holds more than the {_size(info.file_size)} its header gives; refused"
            )
        if count > limits.max_entry_bytes:
            raise ArchiveError(
                f"{library}: entry {name!r} expands past the {_size(limits.max_entry_bytes)} cap per entry "
                "(raise it with --max-entry-mb); refused"
            )
        if count >= RATIO_EXEMPT_BYTES and count > limits.max_ratio * packed:
            raise ArchiveError(
                f"{library}: entry {name!r} expands {_size(packed)} past {_size(count)}, over the compression-ratio "
                f"cap {limits.max_ratio:g} (raise it with --max-ratio); refused as a zip bomb"
            )
        if count > model_left:
            raise ArchiveError(
                f"{library}: entry {name!r} takes the model past the {_size(limits.max_model_bytes)} cap per model "
                "(raise it with --max-model-mb); refused"
            )
        if count > library_left:
            raise ArchiveError(
                f"{library}: entry {name!r} takes the library past the {_size(limits.max_library_bytes)} cap per "
                "library (raise it with --max-total-mb); refused"
            )
        dst.write(chunk)
    return count


@dataclass
class _ArchiveFiles:
    """The file entries of an archive by normalised name ('/' separators, no leading slash), by case-folded name and
    by case-folded file name."""

    exact: dict[str, zipfile.ZipInfo] = field(default_factory=dict)
    folded: dict[str, zipfile.ZipInfo] = field(default_factory=dict)
    named: dict[str, list[zipfile.ZipInfo]] = field(default_factory=dict)

    @classmethod
    def of(cls, archive: zipfile.ZipFile) -> _ArchiveFiles:
        """The index of an open archive's file entries (folders left out)."""
        files = cls()
        for info in archive.infolist():
            name = info.filename.replace("\\", "/").lstrip("/")
            if info.is_dir() or name.endswith("/"):
                continue
            files.exact.setdefault(name, info)
            files.folded.setdefault(name.casefold(), info)
            files.named.setdefault(posixpath.basename(name).casefold(), []).append(info)
        return files


def _texture_member(files: _ArchiveFiles, mtl_folder: str, reference: str) -> tuple[zipfile.ZipInfo | None, bool, str]:
    """(entry, found by its file name, "") for a texture reference of an MTL in archive folder `mtl_folder`: the entry
    at the path it names (relative to the MTL's folder, an absolute one from the archive root; exactly, else ignoring
    case), else the one entry of its file name; (None, False, why) when there is none: the reference climbs above the
    archive root, no entry fits, or several entries have its file name."""
    name = _DRIVE.sub("", reference.strip().replace("\\", "/"))
    path = posixpath.normpath(name.lstrip("/") if name.startswith("/") else posixpath.join(mtl_folder, name))
    if path == ".." or path.startswith("../"):
        return None, False, "points outside the archive; not followed"
    if (info := files.exact.get(path) or files.folded.get(path.casefold())) is not None:
        return info, False, ""
    base = texture_file_name(name)
    same_name = files.named.get(base.casefold(), []) if base else []
    if len(same_name) == 1:
        return same_name[0], True, ""
    if same_name:
        return None, False, f"is not at {path!r} and {len(same_name)} entries are named {base!r}; not extracted"
    return None, False, f"is not in the archive (looked for {path!r} and any entry named {base!r}); not extracted"


def _leaves_folder(folder: str, reference: str) -> bool:
    """Whether a texture reference of an MTL in `folder` (relative to the model's folder) points outside the model's
    folder: an absolute path, a drive, or one climbing above it."""
    name = reference.strip().replace("\\", "/")
    if name.startswith("/") or _DRIVE.match(name):
        return True
    path = posixpath.normpath(posixpath.join(folder, name))
    return path == ".." or path.startswith("../")


def _mtl_text(archive: zipfile.ZipFile, info: zipfile.ZipInfo) -> str:
    """The text of an MTL entry (undecodable bytes kept as surrogates, so it encodes back to the same bytes);
    ArchiveError when it cannot be read or holds over MAX_MTL_SCAN_BYTES (its references could not be checked)."""
    library = _library_name(archive)
    data = _read_capped(archive, info, MAX_MTL_SCAN_BYTES, f"{library}: cannot extract entry {info.filename!r}")
    if data is None:
        raise ArchiveError(
            f"{library}: MTL entry {info.filename!r} holds over {_size(MAX_MTL_SCAN_BYTES)}, which is no material "
            "file; refused"
        )
    return data.decode("utf-8", errors="surrogateescape")


def _read_capped(archive: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, failure: str) -> bytes | None:
    """The bytes of an entry, or None when it holds more than `limit` bytes (read no further than that, whatever
    its header says); ArchiveError "<failure> (why)" when it cannot be read."""
    try:
        with archive.open(info) as fh:
            data = fh.read(limit + 1)
    except _ZIP_ERRORS as exc:
        raise ArchiveError(f"{failure} ({exception_line(exc)})") from None
    return None if len(data) > limit else data


def _referenced_textures(
    archive: zipfile.ZipFile,
    plan: list[tuple[zipfile.ZipInfo, Path]],
    prefix: str,
    target: Path,
    files: dict[str, str],
) -> tuple[list[tuple[zipfile.ZipInfo, Path]], dict[Path, bytes]]:
    """The textures (`map_Kd`) the MTL entries of `plan` name outside the model's folder, or inside it but found
    elsewhere by their file name: ([(entry, TARGET/<its file name>)], added to `files` (case-folded destination ->
    entry name); {MTL destination: its bytes with the references outside cut to their file name}). Cutting them
    keeps the loader inside TARGET: an archive's references are not the user's, and on disk `../..` or an absolute
    path would reach the user's own files. Warns (TextureWarning) about a reference that climbs above the archive
    root, names no entry or several, or whose file name the model already uses for another file; such a texture is
    not extracted. ArchiveError for an MTL entry that cannot be read or is over MAX_MTL_SCAN_BYTES."""
    library = _library_name(archive)
    mtls = [(info, dest) for info, dest in plan if info.filename.lower().endswith(".mtl")]
    entries = _ArchiveFiles.of(archive) if mtls else _ArchiveFiles()
    extra, rewritten = [], {}
    for info, mtl_dest in mtls:
        text = _mtl_text(archive, info)
        mtl_folder = posixpath.dirname(info.filename.replace("\\", "/").lstrip("/"))
        inner = posixpath.relpath(mtl_folder or ".", prefix.rstrip("/") or ".")  # the MTL's folder in TARGET
        references = sorted({r for r in mtl_texture_references(text) if r.strip()})
        outside = {r for r in references if _leaves_folder(inner, r)}
        for reference in references:
            member, by_name, why = _texture_member(entries, mtl_folder, reference)
            said = f"{library}: {info.filename!r}: texture {reference!r}"
            if member is None:
                warn(f"{said} {why}", TextureWarning, 3)
            elif reference not in outside and not by_name:
                continue  # in the model's folder where it points: extracted with it
            elif (problem := _placed_texture(member, reference, target, files, extra)) is not None:
                warn(f"{said}: {problem}", TextureWarning, 3)
        if outside:
            cut = rewrite_mtl_textures(text, {r: texture_file_name(r) or r for r in outside})
            rewritten[mtl_dest] = cut.encode("utf-8", errors="surrogateescape")
    return extra, rewritten


def _placed_texture(
    member: zipfile.ZipInfo, reference: str, target: Path, files: dict[str, str], extra: list
) -> str | None:
    """Plan `member` at TARGET/<the reference's file name> (appended to `extra`, noted in `files`); None, or why it
    is not extracted."""
    if texture_file_name(reference) in ("", ".", ".."):
        return "names no file"
    try:
        safe_member_path(member.filename, target)
        dest = safe_member_path(texture_file_name(reference), target)
    except ArchiveError as exc:
        return str(exc)
    key = str(dest).casefold()
    if key not in files:
        files[key] = member.filename
        extra.append((member, dest))
    elif files[key] != member.filename:
        return f"{member.filename!r} not extracted, the model has its own {dest.name!r}"
    return None


def extract_folder(
    archive: zipfile.ZipFile,
    folder: str,
    target: Path,
    limits: ArchiveLimits | None = None,
    budget: ExtractionBudget | None = None,
) -> list[Path]:
    """Extract every entry under `folder` of an open archive into `target` (paths relative to the folder), and the
    textures its MTL files name in other folders of the archive, each as TARGET/<its file name>, the MTL's
    reference cut to that name (see _referenced_textures; one that climbs above the archive root is warned about
    and not followed).

    Refuses (ArchiveError naming the library and the entry), before writing anything: unsafe names, two entries
    that land on one file (names differing only in case or slash style) and sizes over `limits` by the headers;
    and while writing: real sizes over the caps. `budget` carries the library's running total across calls
    (a fresh one per call when None). On a refusal the files this call wrote are removed.
    """
    limits = limits if limits is not None else (budget.limits if budget is not None else DEFAULT_LIMITS)
    budget = budget if budget is not None else ExtractionBudget(limits)
    library = _library_name(archive)
    root = folder.replace("\\", "/").strip("/")
    prefix = "" if root in ("", ".") else root + "/"
    plan: list[tuple[zipfile.ZipInfo, Path]] = []
    files: dict[str, str] = {}  # case-folded destination -> entry name
    total = 0
    for info in archive.infolist():
        name = info.filename.replace("\\", "/").lstrip("/")
        if info.is_dir() or name.endswith("/") or not name.startswith(prefix):
            continue
        safe_member_path(info.filename, target)  # refuse unsafe names before anything else
        dest = safe_member_path(name[len(prefix) :], target)
        key = str(dest).casefold()
        if key in files:
            raise ArchiveError(
                f"{library}: entries {files[key]!r} and {info.filename!r} both extract to {dest.name!r}; refused"
            )
        files[key] = info.filename
        _check_header(library, info, limits)
        total += info.file_size
        plan.append((info, dest))
    extra, rewritten = _referenced_textures(archive, plan, prefix, target, files)
    for info, dest in extra:
        _check_header(library, info, limits)
        total += info.file_size
        plan.append((info, dest))
    root_key = str(target.resolve()).casefold()
    for key, name in files.items():  # an entry whose path is another entry's folder ("a" and "a/b")
        for parent in Path(key).parents:
            if len(str(parent)) <= len(root_key):
                break
            if str(parent) in files:
                raise ArchiveError(
                    f"{library}: entry {files[str(parent)]!r} is both a file and the folder of {name!r}; refused"
                )
    largest = max(plan, key=lambda item: item[0].file_size)[0] if plan else None
    biggest = f"largest entry {largest.filename!r}, {_size(largest.file_size)}" if largest else "no entries"
    if total > limits.max_model_bytes:
        raise ArchiveError(
            f"{library}: folder {folder!r} is {_size(total)} uncompressed by its headers ({biggest}), over the "
            f"{_size(limits.max_model_bytes)} cap per model (raise it with --max-model-mb); refused"
        )
    if budget.used + total > limits.max_library_bytes:
        raise ArchiveError(
            f"{library}: folder {folder!r} ({_size(total)}; {biggest}) takes the library past the "
            f"{_size(limits.max_library_bytes)} cap per library ({_size(budget.used)} written so far; raise it with "
            "--max-total-mb); refused"
        )
    written: list[Path] = []
    model_used = 0
    try:
        for info, dest in plan:
            written.append(dest)
            try:
                dest.parent.mkdir(parents=True, exist_ok=True)
                source = io.BytesIO(rewritten[dest]) if dest in rewritten else archive.open(info)
                with source as src, open(dest, "wb") as dst:
                    n = _copy_capped(
                        src,
                        dst,
                        library,
                        info,
                        limits,
                        limits.max_model_bytes - model_used,
                        limits.max_library_bytes - budget.used,
                    )
            except _ZIP_ERRORS as exc:
                raise ArchiveError(
                    f"{library}: cannot extract entry {info.filename!r} ({exception_line(exc)})"
                ) from None
            model_used += n
            budget.used += n
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    return written


def extract_models(
    library: str | Path,
    out: str | Path,
    select: Callable[[CatalogEntry], bool] = lambda e: True,
    limits: ArchiveLimits = DEFAULT_LIMITS,
) -> list[tuple[CatalogEntry, Path]]:
    """Extract the selected models into OUT/<slug>/ (model files + `source.json` with name, creator, license),
    each folder atomically; raises ArchiveError naming the library and entry for an unsafe or oversized entry
    (see ArchiveLimits) or a catalog model path the archive lacks."""
    library, out = Path(library), Path(out)
    made = []
    budget = ExtractionBudget(limits)
    entries = read_catalog(library)
    with open_library(library) as archive:
        for entry in entries:
            if not select(entry):
                continue
            folder, _ = member_folder(model_member(archive, entry))
            target = out / model_slug(library.stem, entry)
            with atomic_folder(target) as tmp:
                extract_folder(archive, folder, tmp, budget=budget)
                atomic_write_json(
                    tmp / "source.json",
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
