"""The authors' TM-NET data layout, in and out.

    SRC/<id>/<id>_<part>.mat      fmlogdr (N, 3): log R entries (0,1), (0,2), (1,2);
                                  fms (N, 6): S entries (0,0), (0,1), (0,2), (1,1), (1,2), (2,2)
                                  (raw ACAP features, in the authors' vertex order)
    SRC/<id>/<id>_<part>.png      the part's 1024 x 768 atlas, or <id>_<part>_patch1..6.png
    SRC/<id>/code.mat             optional: `code`, the structure codes (n, 2n+9) (or flattened)

The authors' template has its own vertex order; positions on the grid are the
same as ours, so `vertex_map(their_template_vertices, box)` matches them by
position. Importing writes a prepared data set (data/dataset.py) directly: the
features are permuted into our order, vertices are rebuilt from them, placed at
the structure code's centers when code.mat exists. `.mat` files are read with
scipy.io.loadmat (MATLAB v5/v7; no pickle).

A shape whose files are inconsistent is skipped (LayoutError naming the file
and the problem): a .mat scipy cannot read or that expands past MAX_MAT_BYTES,
arrays of the wrong shape or type (text, cells, structs, sparse, complex),
non-finite values, a code.mat of the wrong size, an atlas or patch PNG whose
header size is not the expected one (checked before decoding).
"""

from __future__ import annotations

import struct
import warnings
import zlib
from pathlib import Path

import numpy as np
import scipy.io

from tmnet_jax.data.dataset import DatasetError, read_atlas_png
from tmnet_jax.data.prepare import PrepareConfig, check_resume, settings, write_manifest, write_shape_folder
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import FolderLock, atomic_write_bytes, atomic_write_json
from tmnet_jax.geometry.acap import ROTATION_CHANNELS, SCALE_CHANNELS, reconstruct_vertices
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.box import TemplateBox, atlas_to_patches, patches_to_atlas, template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh, exception_line
from tmnet_jax.geometry.png import encode_png, png_size
from tmnet_jax.geometry.structure import StructureLayout, structure_codes


class LayoutError(TmnetError, ValueError):
    """A file of the TM-NET layout that is missing or of the wrong shape."""


def vertex_map(their_vertices: np.ndarray, box: TemplateBox) -> np.ndarray:
    """For each of the authors' template vertices (N, 3), the index of our vertex at the same grid position."""
    v = np.asarray(their_vertices, dtype=np.float64)
    if v.shape != (box.num_vertices, 3):
        raise LayoutError(f"the authors' template must have {box.num_vertices} vertices for this grid, got {len(v)}")
    g = np.array(box.grid)
    unit = (v - v.min(0)) / np.where(np.ptp(v, 0) > 0, np.ptp(v, 0), 1.0)
    lattice = np.rint(unit * (g - 1)).astype(np.int64)
    key = lambda lat: (lat[:, 0] * g[1] + lat[:, 1]) * g[2] + lat[:, 2]  # noqa: E731
    ours = key(box.lattice)
    order = np.argsort(ours)
    theirs = key(lattice)
    pos = np.searchsorted(ours[order], theirs)
    found = (pos < len(ours)) & (ours[order][np.minimum(pos, len(ours) - 1)] == theirs)
    mapping = order[np.minimum(pos, len(ours) - 1)]
    if not found.all() or len(np.unique(mapping)) != len(mapping):
        raise LayoutError(
            "the authors' template does not lie on this category's box grid (no one-to-one position match)"
        )
    return mapping


def read_template_vertices(path: str | Path) -> np.ndarray:
    """Vertex positions (N, 3) of the authors' template, in file order (OBJ `v` lines; other formats via trimesh)."""
    path = Path(path)
    if not path.exists():
        raise LayoutError(f"{path}: template file does not exist")
    if path.suffix.lower() == ".obj":
        rows = [line.split()[1:4] for line in path.read_text(errors="replace").splitlines() if line.startswith("v ")]
        try:
            v = np.array(rows, dtype=np.float64)
        except ValueError:
            raise LayoutError(f"{path}: malformed vertex line") from None
    else:
        from tmnet_jax.geometry.mesh_io import load_mesh

        v = load_mesh(path).vertices
    if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
        raise LayoutError(f"{path}: no valid vertex list")
    return v


# Most a .mat may hold, uncompressed: a part's features are N x 9 doubles (156 KiB for the 2168-vertex box), so
# this is hundreds of times any real file, and a compressed bomb is refused before scipy allocates it.
MAX_MAT_BYTES = 64 << 20

# Largest magnitude stored: the data set keeps features and vertices as float32.
_FLOAT32_MAX = float(np.finfo(np.float32).max)


# Element types scipy's v5 reader has a dtype for. Data of any other type (0, 8, 10, 11, 14, 15, 19, >= 20) makes
# scipy <= 1.17 index past its dtype table and crash the process (scipy PR 25349), so such files are refused first.
_MI_NUMBERS = frozenset({1, 2, 3, 4, 5, 6, 7, 9, 12, 13, 16, 17, 18})
_MI_MATRIX, _MI_COMPRESSED = 14, 15
_MX_NUMERIC = range(6, 16)  # double, single, int8 ... uint64
_MX_KINDS = {1: "a cell array", 2: "a struct", 3: "an object", 4: "text", 5: "a sparse matrix", 16: "a function"}


def _element(buf: bytes, pos: int, end: int, order: str, path: Path) -> tuple[int, int, int, int]:
    """(type, byte count, data offset, next offset) of the v5 data element at `pos` (full or small format);
    LayoutError when it runs past `end`."""
    if pos + 8 > end:
        raise LayoutError(f"{path}: truncated .mat (an element header runs past its end)")
    kind, count = struct.unpack_from(order + "II", buf, pos)
    if kind >> 16:  # small data element: up to 4 bytes packed into the tag
        kind, count = kind & 0xFFFF, kind >> 16
        if count > 4:
            raise LayoutError(f"{path}: malformed .mat (small element of {count} bytes)")
        return kind, count, pos + 4, pos + 8
    if pos + 8 + count > end:
        raise LayoutError(f"{path}: truncated .mat (an element of {count} bytes runs past its end)")
    return kind, count, pos + 8, pos + 8 + count + (-count % 8)


def _check_matrix(buf: bytes, start: int, end: int, order: str, path: Path, names: list[str]) -> None:
    """Check one miMATRIX (its contents in buf[start:end]) the way scipy will read it, if it is one of `names`:
    a numeric class whose real (and imaginary) data have number types."""
    if start + 16 > end:
        raise LayoutError(f"{path}: truncated .mat (a variable without its array flags)")
    (flags,) = struct.unpack_from(order + "I", buf, start + 8)  # after the flags element's own tag
    _, _, _, pos = _element(buf, start + 16, end, order, path)  # dimensions
    _, count, data, pos = _element(buf, pos, end, order, path)
    name = bytes(buf[data : data + count]).decode("latin1")
    if name not in names:
        return  # scipy reads only the header of a variable it was not asked for
    mclass = flags & 0xFF
    if mclass not in _MX_NUMERIC:
        raise LayoutError(
            f"{path}: {name} holds {_MX_KINDS.get(mclass, f'MATLAB class {mclass}')}, expected real numbers"
        )
    for part in ("real", "imaginary")[: 1 + bool(flags & 0x800)]:
        kind, _, _, pos = _element(buf, pos, end, order, path)
        if kind not in _MI_NUMBERS:
            raise LayoutError(f"{path}: {name} has {part} data of element type {kind}, not a number type")


def _check_mat(path: Path, names: list[str]) -> None:
    """Refuse a .mat before scipy reads it when it is over MAX_MAT_BYTES (on disk, or once its compressed elements
    are inflated) or when a variable of `names` is not a plain numeric array or has data scipy would crash on.
    MATLAB v4 files (scipy's pure-Python reader) and v7.3 files (refused by scipy) are left to scipy."""
    size = path.stat().st_size
    if size > MAX_MAT_BYTES:
        raise LayoutError(f"{path}: .mat is {size >> 20} MiB, over the {MAX_MAT_BYTES >> 20} MiB limit")
    if scipy.io.matlab.matfile_version(path)[0] != 1:
        return
    buf = path.read_bytes()
    order = "<" if buf[126:128] == b"IM" else ">"  # scipy's own guess
    pos, total = 128, 0
    while pos < len(buf):
        if pos + 8 > len(buf):
            raise LayoutError(f"{path}: truncated .mat ({len(buf) - pos} stray bytes at its end)")
        kind, count = struct.unpack_from(order + "II", buf, pos)  # top-level tags are never small elements
        data, pos = pos + 8, pos + 8 + count
        if kind == _MI_COMPRESSED:
            try:
                element = zlib.decompressobj().decompress(buf[data:pos], MAX_MAT_BYTES + 1 - total)
            except zlib.error:
                raise LayoutError(f"{path}: a compressed .mat element is corrupt") from None
        else:
            element = buf[data:pos] if kind == _MI_MATRIX else b""
        total += len(element) if kind == _MI_COMPRESSED else count
        if total > MAX_MAT_BYTES:
            raise LayoutError(f"{path}: .mat holds over {MAX_MAT_BYTES >> 20} MiB uncompressed (the limit)")
        if kind == _MI_COMPRESSED:  # the inflated stream holds one full miMATRIX tag and its contents
            if len(element) < 8:
                raise LayoutError(f"{path}: a compressed .mat element is empty")
            inner, inner_count = struct.unpack_from(order + "II", element, 0)
            if inner == _MI_MATRIX:
                _check_matrix(element, 8, min(8 + inner_count, len(element)), order, path, names)
        elif kind == _MI_MATRIX:
            _check_matrix(element, 0, len(element), order, path, names)


def _load_mat(path: Path, names: list[str]) -> dict:
    """The variables `names` of a .mat file (those it has); LayoutError naming the file for anything scipy cannot
    read, a file over MAX_MAT_BYTES uncompressed, or a variable of `names` that is not a plain numeric array."""
    try:
        _check_mat(path, names)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # scipy warns about oddities it reads anyway; the checks below decide
            return scipy.io.loadmat(path, variable_names=names)
    except LayoutError:
        raise
    except NotImplementedError:
        raise LayoutError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save it with -v7") from None
    except Exception as exc:  # scipy raises many types for broken files (and MemoryError for absurd sizes)
        raise LayoutError(f"{path}: cannot read .mat ({exception_line(exc)})") from None


_KINDS = {"O": "a cell array or objects", "V": "a struct", "U": "text", "S": "text", "c": "complex numbers"}


def _real_array(path: Path, data: dict, name: str) -> np.ndarray:
    """Variable `name` of a loaded .mat as float64; LayoutError unless it is a finite real numeric array within
    float32 range."""
    if name not in data:
        raise LayoutError(f"{path}: no variable {name!r}")
    value = data[name]
    if not isinstance(value, np.ndarray):
        raise LayoutError(f"{path}: {name} is a {type(value).__name__} (sparse or an object), expected a real array")
    if value.dtype.kind not in "biuf":
        raise LayoutError(f"{path}: {name} holds {_KINDS.get(value.dtype.kind, value.dtype)}, expected real numbers")
    out = value.astype(np.float64)
    bad = int(np.count_nonzero(~(np.abs(out) <= _FLOAT32_MAX)))  # NaN fails the comparison too
    if bad:
        raise LayoutError(f"{path}: {name} has {bad} NaN, infinite or out-of-range values")
    return out


def read_features(path: Path, num_vertices: int) -> np.ndarray:
    """Raw features (N, 9) in the authors' vertex order from one part's .mat; LayoutError naming the file when
    it is unreadable or fmlogdr / fms are not finite real (N, 3) / (N, 6) arrays."""
    data = _load_mat(path, ["fmlogdr", "fms"])
    arrays = []
    for name, width in (("fmlogdr", 3), ("fms", 6)):
        value = _real_array(path, data, name)
        if value.shape != (num_vertices, width):
            raise LayoutError(f"{path}: {name} has shape {value.shape}, expected ({num_vertices}, {width})")
        arrays.append(value)
    return np.concatenate(arrays, axis=1)


def _read_atlas(folder: Path, stem: str, l: int) -> np.ndarray:
    """A part's (3l, 4l, 4) atlas from <stem>.png or its six patches; the PNG headers' sizes are checked before
    anything is decoded."""
    atlas_path = folder / f"{stem}.png"
    if atlas_path.exists():
        width, height = png_size(atlas_path)
        if (width, height) != (4 * l, 3 * l):
            raise LayoutError(f"{atlas_path}: atlas is {width} x {height}, expected {4 * l} x {3 * l}")
        return read_atlas_png(atlas_path)
    patches = []
    for k in range(1, 7):
        path = folder / f"{stem}_patch{k}.png"
        if not path.exists():
            raise LayoutError(f"{folder}: neither {stem}.png nor {path.name}")
        width, height = png_size(path)
        if (width, height) != (l, l):
            raise LayoutError(f"{path}: patch is {width} x {height}, expected {l} x {l}")
        patches.append(read_atlas_png(path))
    return patches_to_atlas(np.stack(patches))


def import_shape(folder: Path, category: str, mapping: np.ndarray, out_shapes: Path, l: int = 256) -> dict:
    """Import one <id> folder into out_shapes/<id>/ (prepared format); returns its summary."""
    cat = get_category(category)
    box = template_box(cat.name, l=l)
    shape_id = folder.name
    n, nv = cat.num_parts, box.num_vertices
    features = np.zeros((n, nv, 9), np.float32)
    vertices = np.zeros((n, nv, 3), np.float32)
    exists = np.zeros(n, np.uint8)
    code = None
    code_path = folder / "code.mat"
    if code_path.exists():
        raw = _real_array(code_path, _load_mat(code_path, ["code"]), "code")
        size = StructureLayout(n).size
        if raw.size != n * size:
            raise LayoutError(f"{code_path}: code has {raw.size} values, expected {n} x {size}")
        code = raw.reshape(n, size)
    atlases = {}
    for i, part in enumerate(cat.parts):
        mat = folder / f"{shape_id}_{part}.mat"
        if not mat.exists():
            continue
        theirs = read_features(mat, nv)
        ours = np.empty_like(theirs)
        ours[mapping] = theirs
        center = code[i, StructureLayout(n).center] if code is not None else None
        try:
            with np.errstate(all="ignore"):
                rebuilt = reconstruct_vertices(ours, box=box, center=center)
        except (np.linalg.LinAlgError, ValueError, FloatingPointError) as exc:
            raise LayoutError(f"{mat}: cannot rebuild vertices from the features ({exception_line(exc)})") from None
        if not (np.abs(rebuilt) <= _FLOAT32_MAX).all():
            raise LayoutError(f"{mat}: the features give NaN, infinite or out-of-range vertices")
        features[i] = ours
        vertices[i] = rebuilt
        exists[i] = 1
        atlases[part] = _read_atlas(folder, f"{shape_id}_{part}", l)
    if not exists.any():
        raise LayoutError(f"{folder}: no <id>_<part>.mat file of a {cat.name} part")
    if code is None:
        boxes = {
            cat.parts[i]: Mesh(vertices[i].astype(np.float64), np.asarray(box.faces), cat.parts[i])
            for i in np.flatnonzero(exists)
        }
        code = structure_codes(boxes, cat)
    present = features[exists == 1].reshape(-1, 9)
    summary = {
        "name": shape_id,
        "parts": [cat.parts[i] for i in np.flatnonzero(exists)],
        "rot_range": [float(present[:, ROTATION_CHANNELS].min()), float(present[:, ROTATION_CHANNELS].max())],
        "scale_range": [float(present[:, SCALE_CHANNELS].min()), float(present[:, SCALE_CHANNELS].max())],
        "source": str(folder),
        "imported_from": "tmnet-layout",
    }
    geometry = {"part_names": np.array(cat.parts), "exists": exists, "vertices": vertices, "features": features}
    geometry["structure"] = code.astype(np.float32)
    write_shape_folder(out_shapes / shape_id, geometry, atlases, summary, import_settings(category, l))
    return summary


def import_settings(category: str, l: int) -> dict:
    """What an imported data set's manifest records as its settings (and a later import must match)."""
    return settings(PrepareConfig(category, bake=BakeConfig(l=l))) | {"imported_from": "tmnet-layout"}


def import_tmnet(
    src: str | Path, category: str, their_template: np.ndarray, out: str | Path, l: int = 256, redo: bool = False
) -> dict:
    """Import every <id> folder of SRC into a prepared data set at OUT; bad shapes are skipped and listed. Every
    run imports every shape again (cheap: nothing is registered), so a damaged shape folder is always rewritten;
    an OUT written with another category or l is ResumeMismatchError unless `redo`. OUT is locked meanwhile."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise LayoutError(f"{src}: folder does not exist")
    box = template_box(category, l=l)
    mapping = vertex_map(their_template, box)
    recorded = import_settings(category, l)
    with FolderLock(out, "data set"):
        check_resume(out, recorded, redo)
        (out / "shapes").mkdir(parents=True, exist_ok=True)
        config = PrepareConfig(category, bake=BakeConfig(l=l))
        done, failed = {}, []
        for folder in sorted(p for p in src.iterdir() if p.is_dir() and not p.name.startswith(".")):
            try:
                done[folder.name] = import_shape(folder, category, mapping, out / "shapes", l)
            except (TmnetError, DatasetError) as exc:
                failed.append({"name": folder.name, "path": str(folder), "reason": str(exc)})
        write_manifest(out, config, done, recorded)
        atomic_write_json(out / "report.json", {"failed": failed, "done": len(done)})
    return {"done": len(done), "failed": failed}


def export_tmnet(dataset, out: str | Path, their_order: np.ndarray, patches: bool = False) -> None:
    """Write a prepared data set in the TM-NET layout, vertices in `their_order`
    (their vertex k = our vertex their_order[k]); atlases whole or as six patches."""
    out = Path(out)
    for shape in dataset.shapes:
        g = dataset.geometry(shape)
        folder = out / shape
        folder.mkdir(parents=True, exist_ok=True)
        for i in np.flatnonzero(g["exists"]):
            part = dataset.parts[i]
            f = g["features"][i].astype(np.float64)[their_order]
            scipy.io.savemat(folder / f"{shape}_{part}.mat", {"fmlogdr": f[:, :3], "fms": f[:, 3:]})
            atlas = dataset.atlas(shape, part)
            if patches:
                for k, patch in enumerate(atlas_to_patches(atlas), start=1):
                    atomic_write_bytes(folder / f"{shape}_{part}_patch{k}.png", encode_png(patch))
            else:
                atomic_write_bytes(folder / f"{shape}_{part}.png", encode_png(atlas))
        scipy.io.savemat(folder / "code.mat", {"code": g["structure"].astype(np.float64)})
