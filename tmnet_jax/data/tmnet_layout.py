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
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import scipy.io

from tmnet_jax.data.dataset import DatasetError, read_png_rgba
from tmnet_jax.data.prepare import PrepareConfig, write_manifest
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_folder, atomic_write_bytes, atomic_write_json
from tmnet_jax.geometry.acap import ROTATION_CHANNELS, SCALE_CHANNELS, reconstruct_vertices
from tmnet_jax.geometry.box import TemplateBox, atlas_to_patches, patches_to_atlas, template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh
from tmnet_jax.geometry.png import encode_png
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


def _load_mat(path: Path) -> dict:
    try:
        return scipy.io.loadmat(path)
    except NotImplementedError:
        raise LayoutError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; save it with -v7") from None
    except Exception as exc:  # scipy raises several types for broken files
        raise LayoutError(f"{path}: cannot read .mat ({type(exc).__name__}: {exc})") from None


def read_features(path: Path, num_vertices: int) -> np.ndarray:
    """Raw features (N, 9) in the authors' vertex order from one part's .mat."""
    data = _load_mat(path)
    for name, width in (("fmlogdr", 3), ("fms", 6)):
        if name not in data:
            raise LayoutError(f"{path}: no variable {name!r}")
        if data[name].shape != (num_vertices, width):
            raise LayoutError(f"{path}: {name} has shape {data[name].shape}, expected ({num_vertices}, {width})")
    return np.concatenate([data["fmlogdr"], data["fms"]], axis=1).astype(np.float64)


def _read_atlas(folder: Path, stem: str, l: int) -> np.ndarray:
    atlas_path = folder / f"{stem}.png"
    if atlas_path.exists():
        atlas = read_png_rgba(atlas_path)
        if atlas.shape[:2] != (3 * l, 4 * l):
            raise LayoutError(f"{atlas_path}: atlas is {atlas.shape[1]} x {atlas.shape[0]}, expected {4 * l} x {3 * l}")
        return atlas
    patches = []
    for k in range(1, 7):
        path = folder / f"{stem}_patch{k}.png"
        if not path.exists():
            raise LayoutError(f"{folder}: neither {stem}.png nor {path.name}")
        patches.append(read_png_rgba(path))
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
    if (folder / "code.mat").exists():
        raw = np.asarray(_load_mat(folder / "code.mat").get("code"), dtype=np.float64)
        size = StructureLayout(n).size
        if raw.size != n * size:
            raise LayoutError(f"{folder / 'code.mat'}: code has {raw.size} values, expected {n} x {size}")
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
        features[i] = ours
        vertices[i] = reconstruct_vertices(ours, box=box, center=center)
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
    with atomic_folder(out_shapes / shape_id) as tmp:
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            part_names=np.array(cat.parts),
            exists=exists,
            vertices=vertices,
            features=features,
            structure=code.astype(np.float32),
        )
        atomic_write_bytes(tmp / "geometry.npz", buffer.getvalue())
        for part, atlas in atlases.items():
            atomic_write_bytes(tmp / f"atlas_{part}.png", encode_png(atlas))
        atomic_write_json(tmp / "summary.json", summary)
    return summary


def import_tmnet(src: str | Path, category: str, their_template: np.ndarray, out: str | Path, l: int = 256) -> dict:
    """Import every <id> folder of SRC into a prepared data set at OUT; bad shapes are skipped and listed."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise LayoutError(f"{src}: folder does not exist")
    box = template_box(category, l=l)
    mapping = vertex_map(their_template, box)
    (out / "shapes").mkdir(parents=True, exist_ok=True)
    config = PrepareConfig(category)
    done, failed = {}, []
    for folder in sorted(p for p in src.iterdir() if p.is_dir() and not p.name.startswith(".")):
        try:
            done[folder.name] = import_shape(folder, category, mapping, out / "shapes", l)
        except (TmnetError, DatasetError) as exc:
            failed.append({"name": folder.name, "path": str(folder), "reason": str(exc)})
    write_manifest(out, config, done)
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
