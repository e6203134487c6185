"""PNG files: the one place images are encoded to and decoded from PNG (OpenCV, no pickle); and
`read_image_rgba` for an image a user gives in any common format (a guide photo: Pillow)."""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.fileio import atomic_write_bytes


class ImageFileError(TmnetError, ValueError):
    """An image file that cannot be read as the expected PNG."""


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

# Largest image read_png_rgba decodes: 8192 x 8192 (256 MiB as RGBA), 64 times an l = 256 atlas. The header is
# checked first, so an absurd IHDR (100000 x 100000) is refused without allocating anything.
MAX_DECODE_PIXELS = 1 << 26


def png_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR header, without decoding the image; ImageFileError naming the file
    when it is missing, not a PNG, or its header is truncated or invalid."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)  # signature (8) + IHDR length, type, width, height, 5 bytes of fields, CRC
    except OSError as exc:
        raise ImageFileError(f"{path}: cannot read ({exc.strerror or type(exc).__name__})") from None
    if not head.startswith(PNG_SIGNATURE):
        raise ImageFileError(f"{path}: not a PNG file (no PNG signature)")
    if len(head) < 24:
        raise ImageFileError(f"{path}: truncated PNG header ({len(head)} bytes)")
    length, kind, width, height = struct.unpack(">I4sII", head[8:24])
    if kind != b"IHDR" or length != 13:
        raise ImageFileError(f"{path}: PNG does not start with an IHDR header")
    if not (0 < width < 2**31 and 0 < height < 2**31):
        raise ImageFileError(f"{path}: PNG header gives an invalid size {width} x {height}")
    return width, height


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


def read_png_rgba(path: str | os.PathLike, max_pixels: int = MAX_DECODE_PIXELS) -> np.ndarray:
    """(H, W, 4) uint8 RGBA from a PNG file; ImageFileError naming the file when it is not a readable 8-bit
    RGBA PNG or its header's size is over `max_pixels` (checked before decoding)."""
    return read_png_exact(path, 4, max_pixels)


def read_png_exact(path: str | os.PathLike, channels: int, max_pixels: int = MAX_DECODE_PIXELS) -> np.ndarray:
    """(H, W, channels) uint8 from a PNG file of exactly that many channels (3 RGB, 4 RGBA); ImageFileError
    naming the file when it is not a readable 8-bit PNG of them or its header's size is over `max_pixels`."""
    kind = {3: "RGB", 4: "RGBA"}[channels]
    width, height = png_size(path)
    if width * height > max_pixels:
        raise ImageFileError(f"{path}: PNG is {width} x {height}, over the {max_pixels} pixel decode limit")
    image = cv2.imread(str(Path(path)), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageFileError(f"{path}: not a readable {kind} PNG")
    found = image.shape[2] if image.ndim == 3 else 1
    if found != channels:
        raise ImageFileError(f"{path}: a PNG of {found} channels, expected {channels} ({kind})")
    if image.dtype != np.uint8:
        raise ImageFileError(f"{path}: PNG has {image.dtype.itemsize * 8}-bit channels, expected 8-bit {kind}")
    if image.shape[:2] != (height, width):  # cannot happen for a valid PNG; the decoder must agree with the header
        raise ImageFileError(f"{path}: decoded size {image.shape[1]} x {image.shape[0]} differs from its header")
    return cv2.cvtColor(image, cv2.COLOR_BGRA2RGBA if channels == 4 else cv2.COLOR_BGR2RGB)


def read_png_rgb(path: str | os.PathLike, max_pixels: int = MAX_DECODE_PIXELS) -> np.ndarray:
    """(H, W, 3) uint8 RGB from any 8-bit PNG (grey, RGB or RGBA; transparency composited on white);
    ImageFileError naming the file when it is not a readable 8-bit PNG or is over `max_pixels`."""
    width, height = png_size(path)
    if width * height > max_pixels:
        raise ImageFileError(f"{path}: PNG is {width} x {height}, over the {max_pixels} pixel decode limit")
    image = cv2.imread(str(Path(path)), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ImageFileError(f"{path}: not a readable PNG")
    if image.dtype != np.uint8:
        raise ImageFileError(f"{path}: PNG has {image.dtype.itemsize * 8}-bit channels, expected 8-bit")
    if image.ndim == 2:
        image = image[..., None]
    channels = image.shape[2]
    if channels in (1, 2):  # grey, grey + alpha
        image = np.concatenate([np.repeat(image[..., :1], 3, axis=2), image[..., 1:]], axis=2)
        channels += 2
    rgb = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2RGB).astype(np.float32)
    if channels == 4:
        alpha = image[..., 3:].astype(np.float32) / 255.0
        rgb = rgb * alpha + 255.0 * (1.0 - alpha)
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8)


def read_image_rgba(path: str | os.PathLike, max_pixels: int = MAX_DECODE_PIXELS) -> np.ndarray:
    """(H, W, 4) uint8 RGBA of an image file Pillow reads (PNG, JPEG, WebP, BMP, TIFF, ...; alpha 255 where the
    file has none); ImageFileError naming the file when it is missing, not an image, or over `max_pixels` (from
    its header, before decoding)."""
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise ImageFileError(f"{path}: no such image file")
    try:
        with Image.open(path) as image:
            width, height = image.size
            if width * height > max_pixels:
                raise ImageFileError(f"{path}: image is {width} x {height}, over the {max_pixels} pixel decode limit")
            return np.asarray(image.convert("RGBA"), np.uint8)
    except ImageFileError:
        raise
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError) as exc:
        raise ImageFileError(f"{path}: not a readable image ({type(exc).__name__}: {exc})") from None
