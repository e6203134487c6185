"""Building and writing the geometry of the box representation of shapes (`tmnet represent`; no textures).

Output folder of one shape:

    boxes/<part>.obj     the registered box of each part (template vertex order)
    boxes.obj            all parts' boxes in one mesh, for viewing
    geometry.npz         part_names (P,), vertices (P, N, 3), features (P, N, 9),
                         structure (n, 2n+9) in category part order
    summary.json         per-part fit (Chamfer), round-trip error, timings, structure
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tmnet_jax.data.raw import load_raw_shape
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_bytes, atomic_write_json
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import save_mesh
from tmnet_jax.geometry.registration import RegistrationConfig
from tmnet_jax.geometry.shape import BoxShape, build_box_shape
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.progress import Progress


def structure_summary(shape: BoxShape) -> dict:
    """The structure codes as named JSON fields, per present part."""
    cat = get_category(shape.category)
    layout = StructureLayout(cat.num_parts)
    out = {}
    for part in shape.parts:
        code = shape.structure[cat.part_index(part)]
        out[part] = {
            "supports": [cat.parts[j] for j in np.flatnonzero(code[layout.supports])],
            "supported_by": [cat.parts[j] for j in np.flatnonzero(code[layout.supported_by])],
            "center": [round(float(x), 6) for x in code[layout.center]],
            "symmetric": bool(code[layout.symmetric]),
            "plane": [round(float(x), 6) for x in code[layout.plane]],
        }
    return out


def shape_summary(shape: BoxShape) -> dict:
    """Numbers of one box shape as a JSON-ready dict."""
    parts = {}
    for name, p in shape.parts.items():
        parts[name] = {
            "chamfer": round(p.chamfer.symmetric, 6),
            "chamfer_box_to_part": round(p.chamfer.a_to_b, 6),
            "chamfer_part_to_box": round(p.chamfer.b_to_a, 6),
            "roundtrip_error": round(p.roundtrip_error, 7),
            "seconds": {k: round(v, 4) for k, v in p.seconds.items()},
        }
    chamfers = [p.chamfer.symmetric for p in shape.parts.values()]
    errors = [p.roundtrip_error for p in shape.parts.values()]
    return {
        "name": shape.name,
        "category": shape.category,
        "num_parts": len(shape.parts),
        "mean_chamfer": round(float(np.mean(chamfers)), 6),
        "max_chamfer": round(float(np.max(chamfers)), 6),
        "mean_roundtrip_error": round(float(np.mean(errors)), 7),
        "parts": parts,
        "structure": structure_summary(shape),
        "units": "chamfer and roundtrip_error are relative to each part's bounding-box diagonal",
    }


def write_box_shape(shape: BoxShape, out_dir: str | Path) -> dict:
    """Write a box shape's meshes, arrays and summary under out_dir; returns the summary."""
    out_dir = Path(out_dir)
    faces = np.asarray(shape.box.faces)
    for name, part in shape.parts.items():
        save_mesh(out_dir / "boxes" / f"{name}.obj", part.vertices, faces)
    names = list(shape.parts)
    all_v = np.concatenate([shape.parts[n].vertices for n in names])
    all_f = np.concatenate([faces + k * len(shape.box.vertices) for k in range(len(names))])
    save_mesh(out_dir / "boxes.obj", all_v, all_f)
    buffer = io.BytesIO()
    np.savez_compressed(
        buffer,
        part_names=np.array(names),
        vertices=np.stack([shape.parts[n].vertices for n in names]).astype(np.float32),
        features=np.stack([shape.parts[n].features for n in names]).astype(np.float32),
        structure=shape.structure.astype(np.float32),
    )
    atomic_write_bytes(out_dir / "geometry.npz", buffer.getvalue())
    summary = shape_summary(shape)
    atomic_write_json(out_dir / "summary.json", summary)
    return summary


@dataclass
class BatchReport:
    """Outcome of a batch job: summaries of the shapes that worked, reasons for those that failed."""

    done: list[dict] = field(default_factory=list)
    failed: list[dict] = field(default_factory=list)

    def to_dict(self) -> dict:
        return {"done": self.done, "failed": self.failed}


def represent_folders(
    folders: list[Path],
    category: str,
    out_dir: Path,
    registration: RegistrationConfig = RegistrationConfig(),
    progress: bool = True,
) -> BatchReport:
    """Box representation of raw shape folders; a shape that fails is skipped and reported."""
    report = BatchReport()
    bar = Progress(len(folders), "represent", enabled=progress)
    for folder in folders:
        folder = Path(folder)
        try:
            parts = load_raw_shape(folder, category)
            shape = build_box_shape(parts, category, name=folder.name, registration=registration)
            report.done.append(write_box_shape(shape, out_dir / folder.name))
        except TmnetError as exc:
            report.failed.append({"name": folder.name, "path": str(folder), "reason": str(exc)})
        bar.update(shape=folder.name)
    bar.close()
    atomic_write_json(out_dir / "report.json", report.to_dict())
    return report


def load_geometry(path: str | Path) -> dict[str, np.ndarray]:
    """Read a geometry.npz written by `write_box_shape` (no pickle)."""
    with np.load(Path(path), allow_pickle=False) as data:
        return {k: data[k] for k in data.files}
