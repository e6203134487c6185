"""Renders that show part labels: every part in the flat color of its name."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.geometry.part_colors import label_color
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import contact_sheet, render, unit_cube_normalization, view_cameras
from tmnet_jax.geometry.textured import TexturedMesh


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
