"""Renderer timing: 12 views at 256 x 256 of a 10-part textured chair; prints JSON.

    python benchmarks/render.py [--repeats 3] [--save sheet.png]

Each part is the chair template box (4332 triangles) scaled and placed, with
its vertices split per face corner so it carries the box's atlas UVs, and a
procedural RGBA atlas texture (one part has see-through slots, so the
transparency re-casts are timed too). The time is the median over repeats of
`render_views` (wall clock; this machine is shared and noisy). Target on the
2-core reference machine: <= 5 s. Not a test: it reports, it does not assert.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time

import numpy as np

from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import contact_sheet, render_views
from tmnet_jax.geometry.textured import Material, TexturedMesh

TARGET_S = 5.0
VIEWS = 12
SIZE = 256

# (size (3,), lower corner (3,)) of each part's box, a chair about 1 unit tall.
PARTS = (
    ((0.50, 0.06, 0.50), (-0.25, 0.40, -0.25)),  # seat
    ((0.50, 0.55, 0.05), (-0.25, 0.46, -0.25)),  # back (see-through slots)
    ((0.05, 0.40, 0.05), (-0.24, 0.00, -0.24)),  # legs
    ((0.05, 0.40, 0.05), (0.19, 0.00, -0.24)),
    ((0.05, 0.40, 0.05), (-0.24, 0.00, 0.19)),
    ((0.05, 0.40, 0.05), (0.19, 0.00, 0.19)),
    ((0.05, 0.05, 0.45), (-0.27, 0.66, -0.22)),  # arm rests
    ((0.05, 0.05, 0.45), (0.22, 0.66, -0.22)),
    ((0.04, 0.20, 0.04), (-0.26, 0.46, 0.17)),  # arm posts
    ((0.04, 0.20, 0.04), (0.22, 0.46, 0.17)),
)


def _atlas(shape: tuple[int, int], hue: int, slots: bool) -> np.ndarray:
    """A (3l, 4l, 4) uint8 RGBA stripe-and-gradient texture; with slots, vertical stripes are transparent."""
    h, w = shape
    rows, cols = np.mgrid[0:h, 0:w]
    rgba = np.empty((h, w, 4), np.uint8)
    rgba[..., 0] = (80 + 40 * hue + 100 * rows / h) % 256
    rgba[..., 1] = np.where((cols // 32) % 2 == 0, 170, 110)
    rgba[..., 2] = (60 + 150 * cols / w).astype(np.uint8)
    rgba[..., 3] = 255
    if slots:
        rgba[..., 3] = np.where((cols // 24) % 3 == 0, 0, 255)
    return rgba


def chair_parts() -> list[TexturedMesh]:
    """Ten textured chair-box parts (vertices split per face corner, UVs from the atlas)."""
    box = template_box("chair")
    corners = box.vertices[box.faces].reshape(-1, 3)
    faces = np.arange(len(corners), dtype=np.int64).reshape(-1, 3)
    uv = box.uv_normalized().reshape(-1, 2)
    parts = []
    for k, (size, lower) in enumerate(PARTS):
        material = Material(f"part{k}", np.ones(4), _atlas(box.atlas_shape, k, slots=k == 1))
        vertices = corners * np.asarray(size) + np.asarray(lower)
        parts.append(
            TexturedMesh(vertices, faces, (material,), np.zeros(len(faces), np.int64), uv=uv, source=f"part{k}")
        )
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--save", default=None, help="also write a contact sheet of the views to this PNG")
    args = parser.parse_args()
    parts = chair_parts()
    times, images = [], None
    for _ in range(max(1, args.repeats)):
        t0 = time.perf_counter()
        images = render_views(parts, views=VIEWS, size=SIZE)
        times.append(time.perf_counter() - t0)
    if args.save:
        save_png(args.save, contact_sheet(images, columns=6))
    seconds = statistics.median(times)
    report = {
        "benchmark": "render",
        "views": VIEWS,
        "size": SIZE,
        "parts": len(parts),
        "triangles": int(sum(len(p.faces) for p in parts)),
        "seconds": round(seconds, 4),
        "target_s": TARGET_S,
        "within_target": seconds <= TARGET_S,
        "repeats": len(times),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
    }
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
