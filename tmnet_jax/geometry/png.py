"""PNG files: the one place images are encoded to and decoded from PNG (OpenCV, no pickle)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.fileio import atomic_write_bytes


class ImageFileError(TmnetError, ValueError):
    """An image file that cannot be read as the expected PNG."""


def encode_png(image: np.ndarray) -> bytes:
    """PNG bytes of an (H, W, 3) RGB or (H, W, 4) RGBA uint8 image."""
    image = np.ascontiguousarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4):
        raise ShapeError(f"PNG images must be (H, W, 3|4) uint8, got {image.shape} {image.dtype}")
    code = cv2.COLOR_RGB2BGR if image.shape[2] == 3 else cv2.COLOR_RGBA2BGRA
    ok, buffer = cv2.imencode(".png", cv2.cvtColor(image, code))
    if not ok:
        raise ShapeError(f"could not encode a {image.shape} image as PNG")
    return buffer.tobytes()


def save_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write an (H, W, 3) RGB or (H, W, 4) RGBA uint8 image to path as a PNG, atomically."""
    atomic_write_bytes(path, encode_png(image))


def read_png_rgba(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 4) uint8 RGBA from a PNG file; ImageFileError naming the file when it is not a readable RGBA PNG."""
    image = cv2.imread(str(Path(path)), cv2.IMREAD_UNCHANGED)
    if image is None or image.ndim != 3 or image.shape[2] != 4:
        raise ImageFileError(f"{path}: not a readable RGBA PNG")
    return cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA)
