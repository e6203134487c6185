"""`tmnet demo`: the most complete job there is, on embedded data.

For now (geometry front end): build the box representation of the built-in
shapes, write meshes, arrays and numbers, and print where they are.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from tmnet_jax.data.builtin import BUILTIN_SHAPES
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.registration import RegistrationConfig
from tmnet_jax.geometry.shape import build_box_shape
from tmnet_jax.pipeline.represent import write_box_shape
from tmnet_jax.progress import Progress


def run_demo(out_dir: str | Path, shapes: list[str] | None = None, progress: bool = True) -> dict:
    """Build and write the box representations of built-in shapes; returns the summary dict.

    Writes OUT/<shape>/... (see pipeline.represent) and OUT/summary.json.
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
        made.append(write_box_shape(shape, out_dir / shape_name))
    all_chamfer = [p["chamfer"] for s in made for p in s["parts"].values()]
    all_error = [p["roundtrip_error"] for s in made for p in s["parts"].values()]
    reg_seconds = [p["seconds"]["registration"] for s in made for p in s["parts"].values()]
    summary = {
        "out": str(out_dir),
        "shapes": made,
        "mean_chamfer": round(float(np.mean(all_chamfer)), 6),
        "max_chamfer": round(float(np.max(all_chamfer)), 6),
        "mean_roundtrip_error": round(float(np.mean(all_error)), 7),
        "mean_registration_seconds": round(float(np.mean(reg_seconds)), 3),
        "total_seconds": round(time.perf_counter() - start, 2),
    }
    atomic_write_json(out_dir / "summary.json", summary)
    return summary
