"""`tmnet demo`: the most complete job there is, on embedded data.

For now (geometry and texture front end): for each built-in shape, build the
box representation (registration, ACAP features, structure codes), bake every
part's RGBA atlas, export the textured boxes (GLB and OBJ + MTL + PNG), render
input and boxes from the 12 evaluation viewpoints and score representation
fidelity by SSIM.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tmnet_jax.data.builtin import BUILTIN_SHAPES, part_color
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.box import seam_consistency
from tmnet_jax.geometry.registration import RegistrationConfig
from tmnet_jax.geometry.shape import build_box_shape
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.pipeline.fidelity import bake_parts, compare_renders, write_textured_boxes
from tmnet_jax.geometry.export import box_part_mesh
from tmnet_jax.geometry.box import patches_to_atlas
from tmnet_jax.pipeline.represent import write_box_shape
from tmnet_jax.progress import Progress


def demo_dataset(out_dir: Path, num: int = 4, workers: int = 2, progress: bool = True) -> dict:
    """Synthesize `num` procedural chairs into OUT/raw_chairs and prepare them into OUT/dataset_chairs."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.prepare import PrepareConfig, prepare
    from tmnet_jax.data.synth import synthesize

    synthesize("chair", num, 0, out_dir / "raw_chairs")
    bar = Progress(num, "prepare chairs", enabled=progress, min_interval=0.0)
    result = prepare(out_dir / "raw_chairs", out_dir / "dataset_chairs", PrepareConfig("chair"), workers=workers,
                     progress=lambda name, reason: bar.update(shape=name))
    bar.close()
    return {"prepare": {k: result[k] for k in ("done", "failed", "seconds")}, "info": Dataset.open(out_dir / "dataset_chairs").info()}


def run_demo(out_dir: str | Path, shapes: list[str] | None = None, progress: bool = True, views: int = 12, size: int = 256,
             synthetic: int = 4) -> dict:
    """Build, bake, export, render and score the built-in shapes, and synthesize and prepare
    `synthetic` procedural chairs; returns the summary dict.

    Writes OUT/<shape>/ (boxes, geometry.npz, boxes.glb, boxes.obj, input.png,
    boxes.png, summary.json), OUT/raw_chairs/, OUT/dataset_chairs/ and OUT/summary.json.
    """
    out_dir = Path(out_dir)
    names = shapes or list(BUILTIN_SHAPES)
    start = time.perf_counter()
    made = []
    for name in names:
        category, build = BUILTIN_SHAPES[name]
        shape_name, parts = build()
        bar = Progress(len(parts), f"{shape_name:>18}", enabled=progress, min_interval=0.0)
        shape = build_box_shape(parts, category, name=shape_name, registration=RegistrationConfig(), progress=lambda p: bar.update(part=p))
        bar.close()
        summary = write_box_shape(shape, out_dir / shape_name)
        textured = {p: TexturedMesh.plain(m, part_color(p)) for p, m in parts.items()}
        patches = bake_parts({p: bp.vertices for p, bp in shape.parts.items()}, textured, shape.box, BakeConfig())
        meshes = {p: box_part_mesh(shape.parts[p].vertices, patches_to_atlas(patches[p]), shape.box, p) for p in patches}
        ssims, renders_in, renders_box = compare_renders(list(textured.values()), list(meshes.values()), views, size)
        write_textured_boxes(meshes, out_dir / shape_name, renders_in, renders_box)
        summary["ssim"] = round(float(np.mean(ssims)), 5)
        summary["view_ssim"] = [round(float(s), 5) for s in ssims]
        summary["seam"] = round(float(np.mean([seam_consistency(p / 255.0) for p in patches.values()])), 6)
        summary["transparent_fraction"] = {p: round(float((v[..., 3] == 0).mean()), 4) for p, v in patches.items()}
        atomic_write_json(out_dir / shape_name / "summary.json", summary)
        made.append(summary)
    all_chamfer = [p["chamfer"] for s in made for p in s["parts"].values()]
    all_error = [p["roundtrip_error"] for s in made for p in s["parts"].values()]
    reg_seconds = [p["seconds"]["registration"] for s in made for p in s["parts"].values()]
    data = demo_dataset(out_dir, synthetic, progress=progress) if synthetic else None
    result = {
        "out": str(out_dir),
        "shapes": made,
        "dataset": data,
        "mean_ssim": round(float(np.mean([s["ssim"] for s in made])), 5),
        "mean_chamfer": round(float(np.mean(all_chamfer)), 6),
        "max_chamfer": round(float(np.max(all_chamfer)), 6),
        "mean_roundtrip_error": round(float(np.mean(all_error)), 7),
        "mean_registration_seconds": round(float(np.mean(reg_seconds)), 3),
        "total_seconds": round(time.perf_counter() - start, 2),
    }
    atomic_write_json(out_dir / "summary.json", result)
    return result
