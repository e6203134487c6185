"""Renders that show part labels: every part in the flat color of its name."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import contact_sheet, render, unit_cube_normalization, view_cameras
from tmnet_jax.geometry.textured import TexturedMesh

# One color per part name (RGBA in [0, 1]); the legend of label renders.
LABEL_COLORS = {
    "back": (0.85, 0.15, 0.15, 1),
    "seat": (0.95, 0.80, 0.10, 1),
    "leg_ver_1": (0.15, 0.35, 0.90, 1),
    "leg_ver_2": (0.10, 0.70, 0.30, 1),
    "leg_ver_3": (0.10, 0.75, 0.85, 1),
    "leg_ver_4": (0.60, 0.25, 0.80, 1),
    "hand_1": (0.95, 0.50, 0.10, 1),
    "hand_2": (0.55, 0.35, 0.15, 1),
    "surface": (0.95, 0.80, 0.10, 1),
    "left_leg1": (0.15, 0.35, 0.90, 1),
    "left_leg2": (0.10, 0.75, 0.85, 1),
    "left_leg3": (0.35, 0.45, 0.65, 1),
    "left_leg4": (0.05, 0.15, 0.45, 1),
    "right_leg1": (0.10, 0.70, 0.30, 1),
    "right_leg2": (0.60, 0.25, 0.80, 1),
    "right_leg3": (0.50, 0.65, 0.20, 1),
    "right_leg4": (0.85, 0.35, 0.60, 1),
    # cars and planes ("body" is both)
    "body": (0.85, 0.15, 0.15, 1),
    "left_front_wheel": (0.15, 0.35, 0.90, 1),
    "right_front_wheel": (0.10, 0.70, 0.30, 1),
    "left_back_wheel": (0.10, 0.75, 0.85, 1),
    "right_back_wheel": (0.60, 0.25, 0.80, 1),
    "left_mirror": (0.95, 0.50, 0.10, 1),
    "right_mirror": (0.95, 0.80, 0.10, 1),
    "left_wing": (0.15, 0.35, 0.90, 1),
    "right_wing": (0.10, 0.70, 0.30, 1),
    "left_tail": (0.10, 0.75, 0.85, 1),
    "right_tail": (0.60, 0.25, 0.80, 1),
    "up_tail": (0.95, 0.80, 0.10, 1),
    "down_tail": (0.55, 0.35, 0.15, 1),
    "front_gear": (0.30, 0.30, 0.30, 1),
    "left_gear": (0.45, 0.45, 0.45, 1),
    "right_gear": (0.20, 0.20, 0.20, 1),
    "left_engine1": (0.95, 0.50, 0.10, 1),
    "right_engine1": (0.85, 0.35, 0.60, 1),
    "left_engine2": (0.50, 0.65, 0.20, 1),
    "right_engine2": (0.05, 0.15, 0.45, 1),
}
UNLABELLED = (0.6, 0.6, 0.6, 1)


def label_color(name: str) -> tuple[float, float, float, float]:
    """The label colour (RGBA in [0, 1]) of a part name; grey for a name without one."""
    return LABEL_COLORS.get(name, UNLABELLED)


def label_meshes(parts: dict[str, TexturedMesh]) -> list[TexturedMesh]:
    """Each part as a flat mesh in its label color (grey for names without one)."""
    return [TexturedMesh.plain(m.mesh, label_color(name)) for name, m in parts.items()]


def caption(image: np.ndarray, text: str) -> np.ndarray:
    """A copy of an RGB image with `text` (first 28 characters) written in its top-left corner."""
    import cv2

    out = image.copy()
    cv2.putText(out, text[:28], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def label_sheet(folders: list[Path], out_png: Path, size: int = 192, view: int = 1, columns: int = 8) -> int:
    """Render every shape folder with part-colored meshes from view `view` of 12 into one captioned sheet."""
    camera = view_cameras(12)[view]
    tiles = []
    for folder in folders:
        parts = load_textured_shape(folder)
        meshes = label_meshes(parts)
        norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
        tiles.append(caption(render(meshes, camera, size, normalization=norm), folder.name))
    save_png(out_png, contact_sheet(tiles, columns=min(columns, len(tiles))))
    return len(tiles)
