"""Guide images for image-guided texturing (paper Sec. 3.4): renders of a shape with per-part masks, and the
per-part crops of an image that condition the image-guided top priors.

The image-condition stage renders every training shape's textured reference (`tmnet_jax.data.references`)
from `views` random cameras near the evaluation views (azimuth uniform in [0, 360), elevation and distance
jittered around 20 degrees and 3 units), keeping for each pixel the index of the part whose opaque surface it
shows (from the same rays). One file per shape, RUN/image_condition/<shape>.npz (`write_guides`, the one
owner of the format):

- images (V, S, S, 3) uint8: the renders (white background, the renderer's lighting);
- part_ids (V, S, S) int16: the category's part index per pixel, -1 for the background;
- cameras (V, 10) float64: eye (3), look-at (3), up (3), vertical field of view (degrees), in the shape's
  unit-cube-normalised frame;
- vgg16 (V, P, 1000) float32, only for `features = "vgg16"`: the VGG16 logits of every part's crop;
- settings: the JSON of the settings the file was made with (a file whose settings differ is re-rendered).

A part's crop (`part_crops`): the square around the bounding box of its mask (10 % margin), resized to
`crop` x `crop`; channels RGB in [-1, 1] times the mask, then the mask itself in [0, 1]. A part that the view
does not show gets a crop of zeros, as does every part of a blank view: the examples of unguided sampling
(`blank_views` per part and shape in the training data), so that one prior samples with and without a guide.
"""

from __future__ import annotations

import json
import zlib
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.fileio import atomic_write_npz, read_npz
from tmnet_jax.geometry.cameras import random_cameras
from tmnet_jax.geometry.crops import VGG16_FEATURES
from tmnet_jax.geometry.render import Camera, Scene
from tmnet_jax.geometry.textured import TexturedMesh

IMAGE_FEATURES = ("learned", "vgg16")
CROP_MARGIN = 0.1  # of the mask's bounding box, on each side
COLOUR_STATISTICS = 7  # the learned encoder's fixed features: RGB mean and standard deviation, mask coverage
RENDER_SETTINGS = (
    "views",
    "size",
    "elevation_deg",
    "elevation_jitter_deg",
    "distance",
    "distance_jitter",
    "fov_deg",
    "seed",
    "features",
)


@dataclass(frozen=True)
class ImageConditionConfig:
    """Image-guided top priors (off by default).

    enabled: the top priors of the seed and the other parts are conditioned on [part geometry, (seed texture),
        features of the guide image inside the part's mask]; the run gains the image-condition stage.
    views: guide renders per training shape; blank_views: unguided examples per part and shape (no image).
    size: render side in pixels; crop: side of a part's crop.
    elevation_deg, elevation_jitter_deg, distance, distance_jitter, fov_deg: the random cameras (the evaluation
        views are at 20 degrees, distance 3, 35 degree field of view); seed: their random stream.
    features: "learned" (a small convolutional encoder trained with the prior, its parameters in the prior's
        checkpoint) or "vgg16" (VGG16 logits of the crop, from local weights: --vgg16).
    encoder_channels, feature_dim: the learned encoder's stride-2 convolutions and its output size (the
        crop's 7 colour statistics follow it).
    geometry_dropout: the share of each part's guide views whose training example has the geometry vector set to
        zeros (the last views x geometry_dropout views, rounded half up). On few training shapes the geometry alone
        identifies a training shape's texture, so a prior that always sees it learns to ignore the image;
        without the geometry it has to read the texture from the image.
    """

    enabled: bool = False
    views: int = 4
    blank_views: int = 1
    size: int = 96
    crop: int = 32
    elevation_deg: float = 20.0
    elevation_jitter_deg: float = 10.0
    distance: float = 3.0
    distance_jitter: float = 0.4
    fov_deg: float = 35.0
    seed: int = 0
    features: str = "learned"
    encoder_channels: tuple[int, ...] = (16, 32, 64)
    feature_dim: int = 32
    geometry_dropout: float = 0.5

    def drops_geometry(self, view: int) -> bool:
        """Whether the training example of guide view `view` (0 .. views - 1) has its geometry zeroed."""
        return view >= self.views - int(self.views * self.geometry_dropout + 0.5)

    @property
    def image_dim(self) -> int:
        """Values the image adds to the top prior's condition vector."""
        return self.feature_dim + COLOUR_STATISTICS if self.features == "learned" else VGG16_FEATURES

    def render_settings(self) -> dict:
        """What a guide file depends on (its `settings`)."""
        return {k: v for k, v in asdict(self).items() if k in RENDER_SETTINGS}


def shape_rng(seed: int, name: str) -> np.random.Generator:
    """The random stream of one shape's cameras: a function of (seed, shape name) only."""
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def guide_cameras(image: ImageConditionConfig, name: str, count: int, stream: int = 0) -> list[Camera]:
    """`count` random guide cameras of shape `name` from the settings' distribution (`random_cameras`): a function
    of (image.seed + stream, name); the training renders use stream 0, the evaluation's guides another."""
    return random_cameras(
        shape_rng(image.seed + stream, name),
        count,
        elevation_deg=image.elevation_deg,
        elevation_jitter_deg=image.elevation_jitter_deg,
        distance=image.distance,
        distance_jitter=image.distance_jitter,
        fov_deg=image.fov_deg,
    )


def render_guides(parts: dict[int, TexturedMesh], cameras: list[Camera], size: int) -> tuple[np.ndarray, np.ndarray]:
    """Renders (V, S, S, 3) uint8 and part ids (V, S, S) int16 (part index, -1 background) of a shape's
    textured parts (part index -> mesh) from each camera, under the unit cube of all parts together."""
    order = sorted(parts)
    scene = Scene([parts[p] for p in order])
    to_part = np.asarray(order + [-1], np.int16)  # owner -1 indexes the last entry
    images, ids = [], []
    for camera in cameras:
        rgb, owner = scene.render_parts(camera, size)
        images.append(rgb)
        ids.append(to_part[owner])
    return np.stack(images), np.stack(ids)


def camera_rows(cameras: list[Camera]) -> np.ndarray:
    """(V, 10) float64: eye, look-at, up, fov_deg of each camera."""
    return np.asarray([[*c.eye, *c.target, *c.up, c.fov_deg] for c in cameras], np.float64).reshape(-1, 10)


def cameras_of(rows: np.ndarray) -> list[Camera]:
    """The cameras of `camera_rows` output."""
    return [Camera(r[0:3], r[3:6], r[6:9], float(r[9])) for r in np.asarray(rows, np.float64)]


def write_guides(
    path: str | Path,
    images: np.ndarray,
    part_ids: np.ndarray,
    cameras: list[Camera],
    settings: dict,
    vgg16: np.ndarray | None = None,
) -> None:
    """Write one shape's guide file atomically (the module docstring's format)."""
    arrays = {
        "images": np.asarray(images, np.uint8),
        "part_ids": np.asarray(part_ids, np.int16),
        "cameras": camera_rows(cameras),
        "settings": np.asarray(json.dumps(settings, sort_keys=True)),
    }
    if vgg16 is not None:
        arrays["vgg16"] = np.asarray(vgg16, np.float32)
    atomic_write_npz(path, **arrays)


def read_guides(path: str | Path, settings: dict | None = None) -> dict[str, np.ndarray] | None:
    """One shape's guide file as arrays; None when it is missing, damaged, of other `settings` (when given),
    or its arrays disagree in shape (a resume renders such a file again)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        data = read_npz(path)
        stored = json.loads(str(data["settings"]))
        images, ids, cameras = data["images"], data["part_ids"], data["cameras"]
    except Exception:  # a damaged or foreign file is not trusted, whatever the reason
        return None
    views = len(images)
    if (
        images.ndim != 4
        or images.shape[-1] != 3
        or images.dtype != np.uint8
        or ids.shape != images.shape[:3]
        or cameras.shape != (views, 10)
    ):
        return None
    if settings is not None and stored != json.loads(json.dumps(settings, sort_keys=True)):
        return None
    if stored.get("features") == "vgg16" and ("vgg16" not in data or data["vgg16"].shape[0] != views):
        return None
    return data


def _square_box(mask: np.ndarray) -> tuple[int, int, int]:
    """(row, column, side) of the square around the mask's bounding box with CROP_MARGIN (may leave the image)."""
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    r0, r1, c0, c1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    side = max(int(np.ceil(max(r1 - r0, c1 - c0) * (1 + 2 * CROP_MARGIN))), 4)
    return int((r0 + r1 - side) // 2), int((c0 + c1 - side) // 2), side


def part_crops(image: np.ndarray, part_ids: np.ndarray, num_parts: int, crop: int) -> np.ndarray:
    """Per-part crops (num_parts, crop, crop, 4) float32 of an image (H, W, 3) uint8 with its part ids (H, W)
    (part index per pixel, -1 elsewhere): RGB in [-1, 1] times the part's mask, then the mask (the module
    docstring); zeros for a part the image does not show."""
    image, part_ids = np.asarray(image), np.asarray(part_ids)
    if image.ndim != 3 or image.shape[-1] != 3 or part_ids.shape != image.shape[:2]:
        raise ShapeError(
            f"part_crops: image (H, W, 3) and part ids (H, W) expected, got {image.shape}, {part_ids.shape}"
        )
    h, w = part_ids.shape
    unit = image.astype(np.float32) / 127.5 - 1.0
    out = np.zeros((num_parts, crop, crop, 4), np.float32)
    for p in range(num_parts):
        mask = part_ids == p
        if not mask.any():
            continue
        r, c, side = _square_box(mask)
        # pad so that the square fits: the padding is outside every mask (zeros after masking)
        pad = max(0, -r, -c, r + side - h, c + side - w)
        layers = np.concatenate([unit * mask[..., None], mask[..., None].astype(np.float32)], axis=-1)
        layers = np.pad(layers, ((pad, pad), (pad, pad), (0, 0)))
        window = layers[r + pad : r + pad + side, c + pad : c + pad + side]
        interpolation = cv2.INTER_AREA if side > crop else cv2.INTER_LINEAR
        out[p] = cv2.resize(window, (crop, crop), interpolation=interpolation)
    return out


def blank_crops(num_parts: int, crop: int) -> np.ndarray:
    """The crops of no image (num_parts, crop, crop, 4): zeros (unguided sampling)."""
    return np.zeros((num_parts, crop, crop, 4), np.float32)
