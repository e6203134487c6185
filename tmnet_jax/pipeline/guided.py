"""The guide image of `tmnet texture --image`: its camera, its per-part masks and crops, and what is written
beside the results.

`prepare_guide` reads the image (any common format; alpha, or a uniform background, marks the foreground),
brings it to the run's guide size (`image_condition.size` on its long side: the crops then match what the
priors were trained on), takes the camera from a camera file (`tmnet_jax.geometry.cameras`) or estimates it
by fitting the shape's silhouette to the foreground, renders the shape's part ids from that camera (which part
each pixel shows) and cuts every part's crop (`part_crops`). Everything is checked before anything is written.

`write_guide` writes OUT/guide/: image.png (the input as given), camera.json (with the silhouette IoU and
whether it was estimated) and masks.png (the image with every part's mask in its label colour).
`guide_view` renders a result from the guide camera and puts it beside the image.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from tmnet_jax.data.image_condition import part_crops
from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.geometry.cameras import (
    estimate_camera,
    fit_size,
    foreground_mask,
    read_camera,
    resize_mask,
    silhouette_iou,
    write_camera,
)
from tmnet_jax.geometry.png import read_image_rgba, save_png
from tmnet_jax.geometry.render import Camera, Scene
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.pipeline.labels import label_color


@dataclass(frozen=True, eq=False)
class Guide:
    """A guide image ready for sampling. path: the file; image (H, W, 3) uint8 at the guide size (composited on
    white); foreground (H, W) bool; camera (the shape's normalised frame); estimated: from the silhouette (else
    from a camera file); iou: the shape's silhouette against the foreground; part_ids (H, W) int16 (part index,
    -1 none); crops (n, S, S, 4): every part's crop; scene: the shape's parts (their masks' source)."""

    path: Path
    image: np.ndarray
    foreground: np.ndarray
    camera: Camera
    estimated: bool
    iou: float
    part_ids: np.ndarray
    crops: np.ndarray
    scene: Scene

    def record(self) -> dict:
        """What summary.json says about the guide."""
        return {
            "image": str(self.path),
            "size": list(self.image.shape[:2]),
            "camera": "estimated from the silhouette" if self.estimated else "from the camera file",
            "silhouette_iou": round(self.iou, 4),
            "parts_seen": int(len({int(p) for p in np.unique(self.part_ids)} - {-1})),
        }


@dataclass(frozen=True)
class GuideOptions:
    """A guide image request of `tmnet texture`: image (None: unguided), its camera file (None: estimated from
    the shape's silhouette), best: list the results most similar to the image first, lpips: an LPIPS model
    (`tmnet_jax.models.lpips.load_lpips`) to rank and score by (None: masked SSIM)."""

    image: str | Path | None = None
    camera: str | Path | None = None
    best: bool = False
    lpips: Any = None


def _on_white(rgba: np.ndarray) -> np.ndarray:
    alpha = rgba[..., 3:].astype(np.float32) / 255.0
    return np.rint(rgba[..., :3] * alpha + 255.0 * (1.0 - alpha)).astype(np.uint8)


def prepare_guide(
    image_path: str | Path,
    meshes: dict[int, TexturedMesh],
    num_parts: int,
    size: int,
    crop: int,
    camera_path: str | Path | None = None,
) -> Guide:
    """The Guide of an image file for a shape's parts (part index -> mesh; the frame is their unit cube):
    the image brought to `size` pixels on its long side; ShapeError / ImageFileError naming the file."""
    image_path = Path(image_path)
    rgba = read_image_rgba(image_path)
    try:
        foreground = foreground_mask(rgba)
    except ShapeError as exc:
        raise ShapeError(f"{image_path}: {exc}") from None
    height, width = fit_size(rgba.shape[:2], size)
    image = cv2.resize(_on_white(rgba), (width, height), interpolation=cv2.INTER_AREA)
    foreground = resize_mask(foreground, (height, width))
    if not foreground.any():
        raise ShapeError(f"{image_path}: no foreground left at {width} x {height} pixels")
    order = sorted(meshes)
    scene = Scene([meshes[p] for p in order])
    if camera_path is not None:
        camera, camera_size = read_camera(camera_path)
        if camera_size[0] * rgba.shape[1] != camera_size[1] * rgba.shape[0]:
            raise ShapeError(
                f"{camera_path}: image_size {camera_size[0]} x {camera_size[1]} (height x width) does not have the "
                f"aspect of {image_path} ({rgba.shape[0]} x {rgba.shape[1]})"
            )
        iou, estimated = silhouette_iou(scene.silhouette(camera, (height, width)), foreground), False
    else:
        estimate = estimate_camera(scene, foreground)
        camera, iou, estimated = estimate.camera, estimate.iou, True
    owner = scene.render_parts(camera, (height, width))[1]
    part_ids = np.asarray(order + [-1], np.int16)[owner]
    crops = part_crops(image, part_ids, num_parts, crop)
    return Guide(image_path, image, foreground, camera, estimated, float(iou), part_ids, crops, scene)


def mask_overlay(guide: Guide, part_names: tuple[str, ...]) -> np.ndarray:
    """(H, W, 3) uint8: the guide image with every part's mask blended half-and-half with its label colour."""
    out = guide.image.astype(np.float32)
    for p in np.unique(guide.part_ids):
        if p < 0:
            continue
        colour = np.asarray(label_color(part_names[p])[:3], np.float32) * 255.0
        mask = guide.part_ids == p
        out[mask] = 0.5 * out[mask] + 0.5 * colour
    return np.rint(out).astype(np.uint8)


def write_guide(out: Path, guide: Guide, part_names: tuple[str, ...]) -> None:
    """OUT/guide/: image<suffix> (the input file as given), camera.json, masks.png (see the module docstring)."""
    folder = out / "guide"
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(guide.path, folder / f"image{guide.path.suffix.lower() or '.png'}")
    write_camera(
        folder / "camera.json",
        guide.camera,
        guide.image.shape[:2],
        silhouette_iou=round(guide.iou, 4),
        estimated=guide.estimated,
    )
    save_png(folder / "masks.png", mask_overlay(guide, part_names))


def render_in_guide_view(guide: Guide, parts: list[TexturedMesh]) -> np.ndarray:
    """(H, W, 3) uint8: a result's parts rendered from the guide camera at the guide's size, in the frame of
    the shape's own meshes (so that the result lines up with the image)."""
    scene = Scene(parts, normalization=guide.scene.normalization)
    return scene.render(guide.camera, guide.image.shape[:2])


def guide_view(guide: Guide, render: np.ndarray, padding: int = 4) -> np.ndarray:
    """The guide image and a render of a result from its camera side by side, (H, 2 W + padding, 3) uint8."""
    h, w = guide.image.shape[:2]
    sheet = np.full((h, 2 * w + padding, 3), 255, np.uint8)
    sheet[:, :w], sheet[:, w + padding :] = guide.image, render
    return sheet


def check_guided_run(textures, workdir) -> None:
    """TmnetError unless the run's priors take a guide image."""
    if textures is None or not textures.image_guided:
        raise TmnetError(
            f"{workdir}: its priors are not image-guided (image_condition.enabled was off when they were trained); "
            "train a run with --set image_condition.enabled=true for --image"
        )
