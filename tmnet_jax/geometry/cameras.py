"""Cameras around a normalised shape: orbit parameters, camera files, foreground masks and the estimate of the
camera that saw a photo (or a render) of a known shape.

Frame. Every camera here lives in the shape's unit-cube-normalised frame (`Scene`'s default: centred, longest
bounding-box side 1), y up, +z the front of the shape. Orbit parameters follow `view_cameras`: azimuth a and
elevation e in degrees, the eye at target + distance * (cos e sin a, sin e, cos e cos a), so a = 0 is in front
(+z) and a = 90 sees the +x side.

Camera file (JSON, one object; lengths in the normalised frame, angles in degrees)::

    {"eye": [x, y, z], "look_at": [x, y, z], "up": [x, y, z], "fov_deg": 35.0, "image_size": [height, width]}

fov_deg is the vertical field of view; image_size is in pixels. Other keys (e.g. "silhouette_iou", written by
the estimate) are allowed and ignored on read. `write_camera` writes it atomically, `read_camera` validates it
and raises ShapeError with one line naming the file and the problem (every missing key at once).

Estimate (`estimate_camera`). Given the scene and a foreground mask (`foreground_mask` of an image), find the
camera whose ray-traced silhouette best overlaps the mask (intersection over union): an exhaustive grid of
orbit cameras looking at the origin, rendered small (coarse_size pixels on the long side), then a
deterministic pattern search from the best few grid cameras over azimuth, elevation, distance and a shift of
the look-at point parallel to the image plane, rendered at fine_size, and a last polish with finer steps at
the mask's resolution (at most 256 pixels on the long side). The field of view is not estimated: it stays
fixed and the distance absorbs the shape's apparent scale. Seen from the opposite direction a silhouette is
(up to perspective) its own mirror image, so a mirror-symmetric shape shows nearly the same silhouette from
two views (e.g. front-left from above and back-left from below): the estimate is unambiguous only for
shapes without mirror symmetry, and perspective breaks the tie only weakly.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, Sequence

import cv2
import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.fileio import atomic_write_json, read_json
from tmnet_jax.geometry.render import Camera, Scene

UP = (0.0, 1.0, 0.0)
CAMERA_KEYS = ("eye", "look_at", "up", "fov_deg", "image_size")

# The final IoU is measured on renders of at most this many pixels on the long side (a larger mask is
# shrunk to it): at 256 px one pixel is ~0.4% of the frame, finer than the estimate's own precision.
FINAL_MAX_SIDE = 256
# Elevations beyond this make up=(0, 1, 0) nearly parallel to the view; the search stays inside.
MAX_ELEVATION_DEG = 85.0
# Pattern-search start steps: azimuth, elevation (degrees), distance, look-at shift x, y (scene units); halved
# after a sweep without improvement while the angle step is >= MIN_ANGLE_STEP_DEG (last sweep at 0.47 deg).
REFINE_STEPS = (7.5, 7.5, 0.3, 0.05, 0.05)
MIN_ANGLE_STEP_DEG = 0.4
MAX_REFINE_EVALUATIONS = 400
# The last polish, at the final resolution: finer steps (sweeps at 1, 0.5, 0.25, 0.125 deg) and a tighter budget
# (a 256-pixel render costs ~7x a 96-pixel one).
POLISH_STEPS = (1.0, 1.0, 0.04, 0.01, 0.01)
POLISH_MIN_ANGLE_STEP_DEG = 0.1
POLISH_EVALUATIONS = 150


def _orbit_offset(azimuth_deg: float, elevation_deg: float, distance: float) -> np.ndarray:
    """(3,) eye - target of an orbit camera (view_cameras' convention)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    return distance * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])


def orbit_camera(
    azimuth_deg: float,
    elevation_deg: float,
    distance: float,
    fov_deg: float = 35.0,
    target: Sequence[float] = (0.0, 0.0, 0.0),
) -> Camera:
    """The camera `distance` (scene units) from `target` (3,) at azimuth / elevation (degrees), looking at the
    target with up (0, 1, 0) and vertical field of view fov_deg (degrees).

    Same convention as `view_cameras`: orbit_camera(360 * k / n, 20, 3) is view_cameras(n)[k]."""
    if not (isinstance(distance, Real) and distance > 0):
        raise ShapeError(f"camera distance must be positive, got {distance}")
    if not (isinstance(elevation_deg, Real) and -90.0 < elevation_deg < 90.0):
        raise ShapeError(f"elevation_deg must lie in (-90, 90), got {elevation_deg}")
    target = np.asarray(target, dtype=np.float64)
    eye = _orbit_offset(float(azimuth_deg), float(elevation_deg), float(distance)) + target
    return Camera(eye, target, np.array(UP), fov_deg)


def orbit_parameters(camera: Camera) -> tuple[float, float, float]:
    """(azimuth_deg in [0, 360), elevation_deg in [-90, 90], distance) of camera's eye relative to its
    target: the inverse of `orbit_camera` (the up vector and fov are not part of it)."""
    x, y, z = camera.eye - camera.target
    distance = float(math.sqrt(x * x + y * y + z * z))
    elevation = math.degrees(math.asin(max(-1.0, min(1.0, y / distance))))
    azimuth = math.degrees(math.atan2(x, z)) % 360.0
    return float(azimuth), float(elevation), distance


def random_cameras(
    rng: np.random.Generator,
    count: int,
    elevation_deg: float = 20.0,
    elevation_jitter_deg: float = 10.0,
    distance: float = 3.0,
    distance_jitter: float = 0.4,
    fov_deg: float = 35.0,
) -> list[Camera]:
    """`count` orbit cameras looking at the origin: azimuth uniform in [0, 360) degrees, elevation uniform in
    elevation_deg +- elevation_jitter_deg (degrees), distance uniform in distance +- distance_jitter (scene
    units), drawn from rng in that order per camera."""
    if int(count) != count or count < 0:
        raise ShapeError(f"camera count must be a non-negative integer, got {count}")
    lo, hi = elevation_deg - abs(elevation_jitter_deg), elevation_deg + abs(elevation_jitter_deg)
    if not -90.0 < lo <= hi < 90.0:
        raise ShapeError(f"elevations {lo}..{hi} must lie in (-90, 90)")
    if not distance - abs(distance_jitter) > 0:
        raise ShapeError(f"distances {distance} +- {distance_jitter} must stay positive")
    cameras = []
    for _ in range(int(count)):
        azimuth = rng.uniform(0.0, 360.0)
        elevation = rng.uniform(lo, hi)
        radius = rng.uniform(distance - abs(distance_jitter), distance + abs(distance_jitter))
        cameras.append(orbit_camera(azimuth, elevation, radius, fov_deg))
    return cameras


# ----------------------------------------------------------------------------------------------- camera files


def camera_record(camera: Camera, image_size: int | Sequence[int]) -> dict[str, Any]:
    """The camera file's JSON object for camera and image_size (an int, square, or (height, width) pixels):
    {"eye", "look_at", "up": [3 floats], "fov_deg": float, "image_size": [height, width] ints}."""
    height, width = _image_size(image_size, "image_size")
    return {
        "eye": [float(v) for v in camera.eye],
        "look_at": [float(v) for v in camera.target],
        "up": [float(v) for v in camera.up],
        "fov_deg": float(camera.fov_deg),
        "image_size": [height, width],
    }


def write_camera(path: str | os.PathLike, camera: Camera, image_size: int | Sequence[int], **extra: Any) -> None:
    """Write camera's file (`camera_record`) atomically; extra keys (e.g. silhouette_iou=0.97) are added to
    the object and ignored by `read_camera`. They may not replace the camera's own keys."""
    clash = sorted(set(extra) & set(CAMERA_KEYS))
    if clash:
        raise ShapeError(f"{path}: extra keys {', '.join(clash)} would replace the camera's own")
    atomic_write_json(path, {**camera_record(camera, image_size), **extra})


def read_camera(path: str | os.PathLike) -> tuple[Camera, tuple[int, int]]:
    """(Camera, (height, width)) from a camera file. ShapeError with one line naming the file and the
    problem when it is missing, unreadable, not a JSON object, lacks keys (all are named), or has values of
    the wrong type, non-finite numbers, a fov outside (0, 180), an image size that is not two positive
    integers, eye == look_at or up parallel to the viewing direction."""
    try:
        record = read_json(path, "no such camera file", ShapeError)
    except (OSError, RecursionError) as exc:  # a folder, no permission, absurd nesting (read_json handles
        # only a missing file and bad JSON)
        raise ShapeError(f"{path}: cannot read camera file ({type(exc).__name__})") from None
    if not isinstance(record, dict):
        raise ShapeError(f"{path}: a camera file must hold a JSON object, got {type(record).__name__}")
    missing = [key for key in CAMERA_KEYS if key not in record]
    if missing:
        raise ShapeError(f"{path}: camera file lacks key(s) {', '.join(missing)}")
    try:
        eye, look_at, up = (_vector3(record[key], key) for key in ("eye", "look_at", "up"))
        fov = _fov(record["fov_deg"])
        size = _image_size(record["image_size"], "image_size")
        _check_view(eye, look_at, up)
        camera = Camera(eye, look_at, up, fov)
    except ShapeError as exc:
        raise ShapeError(f"{path}: {exc}") from None
    return camera, size


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


def _vector3(value: Any, key: str) -> np.ndarray:
    """(3,) float64 from a JSON list of three finite numbers, else ShapeError naming key."""
    if not (isinstance(value, (list, tuple)) and len(value) == 3 and all(_is_number(v) for v in value)):
        raise ShapeError(f"{key} must be a list of three numbers, got {value!r}")
    try:
        v = np.array(value, dtype=np.float64)
    except OverflowError:  # a JSON integer beyond float64
        v = np.full(3, np.inf)
    if not np.all(np.isfinite(v)):
        raise ShapeError(f"{key} must be three finite numbers, got {value!r}")
    return v


def _fov(value: Any) -> float:
    if not (_is_number(value) and 0.0 < float(value) < 180.0):
        raise ShapeError(f"fov_deg must be a number in (0, 180) degrees, got {value!r}")
    return float(value)


def _image_size(value: Any, key: str) -> tuple[int, int]:
    """(height, width) from an int or two positive integers (integral floats accepted), else ShapeError."""
    pair = [value, value] if _is_number(value) else value
    if not (isinstance(pair, (list, tuple)) and len(pair) == 2 and all(_is_positive_integer(v) for v in pair)):
        raise ShapeError(f"{key} must be [height, width], two positive integers, got {value!r}")
    return int(pair[0]), int(pair[1])


def _is_positive_integer(value: Any) -> bool:
    if not _is_number(value):
        return False
    if not isinstance(value, Integral) and not (math.isfinite(value) and value == int(value)):
        return False
    return value >= 1


def _check_view(eye: np.ndarray, look_at: np.ndarray, up: np.ndarray) -> None:
    forward = look_at - eye
    if not np.linalg.norm(forward) > 0:
        raise ShapeError("eye and look_at coincide")
    if not np.linalg.norm(np.cross(forward, up)) > 1e-9 * np.linalg.norm(forward) * np.linalg.norm(up):
        raise ShapeError("up is zero or parallel to the viewing direction (look_at - eye)")


# ------------------------------------------------------------------------------------------------------ masks


def foreground_mask(image: np.ndarray, threshold: float = 10.0) -> np.ndarray:
    """(H, W) bool foreground of an (H, W, 4) RGBA or (H, W, 3) RGB uint8 image.

    An RGBA image with any alpha below 255 is cut out by its alpha: foreground = alpha >= 128. Otherwise
    the background colour is the per-channel median of the 1-pixel image border and foreground = the
    pixels whose largest channel difference from it exceeds threshold (0..255 levels). ShapeError when no
    pixel is foreground (the caller adds the file name)."""
    image = np.asarray(image)
    if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] not in (3, 4) or min(image.shape[:2]) < 1:
        raise ShapeError(f"image must be (H, W, 3) or (H, W, 4) uint8, got {image.shape} {image.dtype}")
    if image.shape[2] == 4 and (image[..., 3] < 255).any():
        mask = image[..., 3] >= 128
    else:
        rgb = image[..., :3].astype(np.int16)
        border = np.concatenate([rgb[0], rgb[-1], rgb[:, 0], rgb[:, -1]])  # (2H + 2W, 3)
        background = np.median(border, axis=0)
        mask = np.abs(rgb - background).max(axis=-1) > threshold
    if not mask.any():
        raise ShapeError("image has no foreground (every pixel is transparent or background-coloured)")
    return mask


def silhouette_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two (H, W) bool masks, in [0, 1]; 0 when both are empty."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ShapeError(f"masks must have one shape, got {a.shape} and {b.shape}")
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 0.0


def resize_mask(mask: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """(height, width) bool: mask (H, W) bool resampled by area averaging, then thresholded at one half."""
    height, width = size
    if mask.shape == (height, width):
        return mask.astype(bool)
    area = cv2.resize(mask.astype(np.float32), (width, height), interpolation=cv2.INTER_AREA)
    return area > 0.5


def fit_size(shape: tuple[int, int], long_side: int) -> tuple[int, int]:
    """(height, width) with the aspect of shape (H, W) and long_side pixels on the longer side (>= 1 each)."""
    height, width = shape
    scale = long_side / max(height, width)
    return max(1, round(height * scale)), max(1, round(width * scale))


def view_angle_error(a: Camera, b: Camera) -> float:
    """Angle in degrees, in [0, 180], between the viewing directions (eye - target, normalised) of a and b."""
    da, db = a.eye - a.target, b.eye - b.target
    cos = float(np.dot(da, db) / (np.linalg.norm(da) * np.linalg.norm(db)))
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))


# --------------------------------------------------------------------------------------------------- estimate


@dataclass(frozen=True)
class CameraEstimate:
    """The result of `estimate_camera`.

    camera: the estimated Camera (normalised frame, the given fov); iou: its silhouette IoU in [0, 1] against
    the mask at the mask's own resolution (capped at FINAL_MAX_SIDE pixels on the long side, the mask shrunk
    to match); coarse_iou: the coarse-grid IoU of the grid camera the winning refinement started from;
    evaluations: silhouettes rendered (all stages); seconds: wall time of the estimate."""

    camera: Camera
    iou: float
    coarse_iou: float
    evaluations: int
    seconds: float


class _Objective:
    """Silhouette IoU against one mask (H, W) bool of orbit parameters p = (azimuth, elevation, distance,
    shift x, shift y): the look-at point is shift x * right + shift y * up of the orbit camera at (azimuth,
    elevation), a shift parallel to its image plane. Caches scores (a pattern search revisits points) and
    counts renders in counter[0]."""

    def __init__(self, scene: Scene, fov_deg: float, mask: np.ndarray, counter: list[int]):
        self.scene, self.fov_deg, self.mask, self.counter = scene, fov_deg, mask, counter
        self.cache: dict[tuple[float, ...], float] = {}

    def camera(self, p: Sequence[float]) -> Camera:
        azimuth, elevation, distance, shift_x, shift_y = (float(v) for v in p)
        centred = orbit_camera(azimuth, elevation, distance, self.fov_deg)
        right, up, _ = centred.basis()
        return orbit_camera(azimuth, elevation, distance, self.fov_deg, shift_x * right + shift_y * up)

    def __call__(self, p: Sequence[float]) -> float:
        key = tuple(round(float(v), 9) for v in p)
        if key not in self.cache:
            self.counter[0] += 1
            self.cache[key] = silhouette_iou(self.scene.silhouette(self.camera(p), self.mask.shape), self.mask)
        return self.cache[key]


def _grid(azimuths: int, elevations: Sequence[float], distances: Sequence[float]) -> list[tuple[float, ...]]:
    """Orbit parameters (azimuth, elevation, distance, 0, 0) of the coarse grid, azimuth-major."""
    return [
        (360.0 * k / azimuths, float(e), float(d), 0.0, 0.0)
        for k in range(azimuths)
        for e in elevations
        for d in distances
    ]


def _distinct_best(grid: list[tuple[float, ...]], scores: list[float], count: int, min_angle_deg: float) -> list[int]:
    """Indices of up to count grid cameras by falling score (ties: grid order), each viewing at least
    min_angle_deg away from those already picked, so the refinements start in different basins."""
    order = sorted(range(len(grid)), key=lambda i: (-scores[i], i))
    picked: list[int] = []
    for i in order:
        direction = _orbit_offset(*grid[i][:2], 1.0)
        if all(_angle(direction, _orbit_offset(*grid[j][:2], 1.0)) >= min_angle_deg for j in picked):
            picked.append(i)
            if len(picked) == count:
                break
    return picked


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(u, v))))))


def _pattern_search(
    objective: _Objective,
    start: Sequence[float],
    steps: Sequence[float],
    min_angle_step: float,
    min_distance: float,
    max_evaluations: int = MAX_REFINE_EVALUATIONS,
) -> tuple[tuple[float, ...], float]:
    """(parameters, IoU): compass search from start. Each sweep tries +-step on every coordinate in turn and
    moves to the first improvement at once; a sweep with no improvement halves all steps, until the angle
    steps fall below min_angle_step degrees (or max_evaluations new renders were spent). Elevation stays
    within +-MAX_ELEVATION_DEG, distance >= min_distance."""
    best = tuple(float(v) for v in start)
    best_iou = objective(best)
    steps = [float(s) for s in steps]
    budget = objective.counter[0] + max_evaluations
    while steps[0] >= min_angle_step and objective.counter[0] < budget:
        improved = False
        for i in range(len(best)):
            for sign in (1.0, -1.0):
                trial = list(best)
                trial[i] += sign * steps[i]
                if abs(trial[1]) > MAX_ELEVATION_DEG or trial[2] < min_distance:
                    continue
                iou = objective(trial)
                if iou > best_iou:
                    best, best_iou, improved = tuple(trial), iou, True
                    break
        if not improved:
            steps = [s / 2.0 for s in steps]
    return best, best_iou


def _check_estimate_args(mask: np.ndarray, coarse_size, fine_size, azimuths, elevations, distances) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2 or min(mask.shape) < 1:
        raise ShapeError(f"mask must be a non-empty (H, W) array, got shape {mask.shape}")
    mask = mask.astype(bool)
    if not mask.any():
        raise ShapeError("mask has no foreground")
    for name, value in (("coarse_size", coarse_size), ("fine_size", fine_size), ("azimuths", azimuths)):
        if int(value) != value or value < 1:
            raise ShapeError(f"{name} must be a positive integer, got {value}")
    if not elevations or not all(-90.0 < e < 90.0 for e in elevations):
        raise ShapeError(f"elevations must be a non-empty list in (-90, 90) degrees, got {elevations}")
    if not distances or not all(d > 0 for d in distances):
        raise ShapeError(f"distances must be a non-empty list of positive numbers, got {distances}")
    return mask


def estimate_camera(
    scene: Scene,
    mask: np.ndarray,
    *,
    fov_deg: float = 35.0,
    coarse_size: int = 48,
    fine_size: int = 96,
    azimuths: int = 24,
    elevations: Sequence[float] = (-10.0, 5.0, 20.0, 35.0, 50.0),
    distances: Sequence[float] = (2.5, 3.0, 3.6),
    starts: int = 4,
) -> CameraEstimate:
    """The camera (vertical fov fov_deg degrees, up (0, 1, 0)) whose silhouette of scene best overlaps mask:
    a CameraEstimate.

    mask: (H, W) bool foreground of an image of the scene's shape (`foreground_mask`), any size; renders
    keep its aspect ratio (sizes below are its long side). `starts` grid cameras are refined. Deterministic:
      1. every orbit camera looking at the origin with azimuth 0, 360/azimuths, ... degrees, the given
         elevations (degrees) and distances (normalised scene units) is scored by silhouette IoU against
         the mask shrunk to coarse_size pixels on its long side (area average, > 0.5);
      2. the best `starts` grid cameras (at least 1.5 azimuth steps apart in view direction) are each refined
         by `_pattern_search` at fine_size pixels over azimuth, elevation, distance and a shift of the look-at
         point parallel to the image plane, from steps (7.5 deg, 7.5 deg, 0.3, 0.05, 0.05) halved until the
         angle steps are ~0.5 deg (REFINE_STEPS, MIN_ANGLE_STEP_DEG);
      3. the best refined camera is polished by the same search with finer steps (POLISH_STEPS, down to
         ~0.125 deg) at the mask's own resolution, capped at FINAL_MAX_SIDE (256) pixels on the long side
         (a larger mask is shrunk to that, for speed), where its IoU is also reported.
    The field of view is not estimated: it stays fov_deg and the distance absorbs the apparent scale. The
    camera is in the scene's (normalised) frame.
    """
    began = time.perf_counter()
    mask = _check_estimate_args(mask, coarse_size, fine_size, azimuths, elevations, distances)
    counter = [0]

    def objective(long_side: int) -> _Objective:
        return _Objective(scene, fov_deg, resize_mask(mask, fit_size(mask.shape, long_side)), counter)

    coarse = objective(int(coarse_size))
    grid = _grid(int(azimuths), elevations, distances)
    scores = [coarse(p) for p in grid]
    picked = _distinct_best(grid, scores, max(1, int(starts)), 1.5 * 360.0 / int(azimuths))

    fine = objective(int(fine_size))
    min_distance = 0.25 * min(distances)
    refined = [_pattern_search(fine, grid[i], REFINE_STEPS, MIN_ANGLE_STEP_DEG, min_distance) for i in picked]
    winner = max(range(len(refined)), key=lambda k: (refined[k][1], -k))
    best = refined[winner][0]

    final = objective(min(max(mask.shape), FINAL_MAX_SIDE))
    best, iou = _pattern_search(final, best, POLISH_STEPS, POLISH_MIN_ANGLE_STEP_DEG, min_distance, POLISH_EVALUATIONS)
    return CameraEstimate(
        camera=final.camera(best),
        iou=iou,
        coarse_iou=float(scores[picked[winner]]),
        evaluations=counter[0],
        seconds=time.perf_counter() - began,
    )
