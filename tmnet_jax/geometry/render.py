"""A CPU ray tracer for textured meshes (trimesh + embree): the multi-view
renders that the evaluation protocol (12 views) and the generation figures
(6 views) are made of.

Conventions: y is up, +z is the front of a shape, images are (H, W, 3) uint8
RGB with row 0 at the top, lengths are in the units of the (normalised) scene.
Every render has a white background and the same camera-relative lighting
(`lighting`), so renders of different shapes and views compare directly.

Public API:
    Camera(eye, target, up=(0, 1, 0), fov_deg=35.0)      .rays(height, width)
    view_cameras(count=12, elevation_deg=20, distance=3, fov_deg=35) -> [Camera]
    unit_cube_normalization(vertices)                      -> (center (3,), scale)
    lighting(normals, camera)                              -> (M,) factor in [0, 1]
    render(meshes, camera, size=256, normalization=None, max_layers=8) -> (H, W, 3) uint8
    render_views(meshes, views=12, size=256, normalization=None) -> [(H, W, 3) uint8]
    Scene(meshes, normalization=None)  one scene rendered from many cameras:
        .render(camera, size) -> (H, W, 3) uint8, .render_parts(camera, size) -> (rgb, part ids (H, W) int16),
        .silhouette(camera, size) -> (H, W) bool
    contact_sheet(images, columns=None, padding=4)         -> (H', W', 3) uint8
    (tmnet_jax.geometry.png.save_png writes them)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import trimesh
from trimesh.ray.ray_pyembree import RayMeshIntersector

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.textured import TexturedMesh, concatenate

# Lights in camera coordinates (right, up, towards the viewer): a key light from
# the upper left and a weaker fill light from the lower right, plus ambient.
AMBIENT = 0.3
LIGHTS_CAMERA = (
    (np.array([-0.45, 0.6, 0.66]), 0.6),
    (np.array([0.6, -0.25, 0.76]), 0.25),
)

# Alpha below this is a hole: the ray goes on through the surface.
ALPHA_CUTOFF = 0.5

# How far past a transparent hit a ray is re-cast, as a fraction of the scene's
# bounding-box diagonal. Embree works in float32; trimesh rescales the scene to a
# ~100-unit box, so its precision there is ~1e-7 of the diagonal. 1e-5 clears that
# by two orders of magnitude while skipping only surfaces closer than 1e-5.
RECAST_EPSILON = 1e-5


def _unit(v: np.ndarray) -> np.ndarray:
    """Rows of v (..., 3) scaled to unit length (zero rows stay zero)."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


def _as_vector3(value, name: str) -> np.ndarray:
    """A finite (3,) float64 array, else ShapeError."""
    try:
        v = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ShapeError(f"camera {name} must be three numbers, got {value!r}") from None
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ShapeError(f"camera {name} must be three finite numbers, got {value!r}")
    return v


@dataclass(frozen=True, eq=False)
class Camera:
    """A perspective pinhole camera.

    eye (3,) position, target (3,) point it looks at, up (3,) the world
    direction that is up in the image, fov_deg the vertical field of view in
    degrees (the horizontal one follows from the image aspect ratio).
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    fov_deg: float = 35.0

    def __post_init__(self):
        for name in ("eye", "target", "up"):
            object.__setattr__(self, name, _as_vector3(getattr(self, name), name))
        if not 0.0 < float(self.fov_deg) < 180.0:
            raise ShapeError(f"camera fov_deg must lie in (0, 180), got {self.fov_deg}")
        forward = self.target - self.eye
        if np.linalg.norm(forward) == 0:
            raise ShapeError("camera eye and target coincide")
        if np.linalg.norm(np.cross(forward, self.up)) <= 1e-9 * np.linalg.norm(forward) * np.linalg.norm(self.up):
            raise ShapeError("camera up is parallel to the viewing direction")

    def basis(self) -> np.ndarray:
        """(3, 3) world rows: right, up, back (the viewing direction is -back)."""
        forward = _unit(self.target - self.eye)
        right = _unit(np.cross(forward, self.up))
        up = np.cross(right, forward)
        return np.stack([right, up, -forward])

    def rays(self, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
        """Rays through the pixel centres of a (height, width) image, row-major,
        row 0 at the top: origins (H*W, 3) (all the eye) and unit directions (H*W, 3)."""
        height, width = _image_size((height, width))
        right, up, back = self.basis()
        half_h = math.tan(math.radians(float(self.fov_deg)) / 2.0)
        half_w = half_h * width / height
        x = ((np.arange(width) + 0.5) / width * 2.0 - 1.0) * half_w
        y = (1.0 - (np.arange(height) + 0.5) / height * 2.0) * half_h
        xx, yy = np.meshgrid(x, y)  # (H, W)
        directions = xx.reshape(-1, 1) * right + yy.reshape(-1, 1) * up - back
        origins = np.broadcast_to(self.eye, directions.shape).copy()
        return origins, _unit(directions)


def view_cameras(
    count: int = 12, elevation_deg: float = 20.0, distance: float = 3.0, fov_deg: float = 35.0
) -> list[Camera]:
    """`count` cameras on a circle around the origin, looking at it.

    Azimuths are 360/count degrees apart, the first in front of the shape (eye
    (0, h, d) on the +z side), going counter-clockwise seen from above (the
    second view sees the shape's +x side); all are raised by elevation_deg
    (degrees) and lie `distance` from the origin. With the defaults the eight
    corners of the unit cube [-0.5, 0.5]^3 stay within 90% of the half-frame at
    every azimuth, so a unit-cube-normalised shape is never cut off.
    """
    if int(count) != count or count < 1:
        raise ShapeError(f"view count must be a positive integer, got {count}")
    if not distance > 0:
        raise ShapeError(f"camera distance must be positive, got {distance}")
    if not -90.0 < elevation_deg < 90.0:
        raise ShapeError(f"elevation_deg must lie in (-90, 90), got {elevation_deg}")
    e = math.radians(elevation_deg)
    cameras = []
    for k in range(int(count)):
        a = math.radians(360.0 * k / count)
        eye = distance * np.array([math.cos(e) * math.sin(a), math.sin(e), math.cos(e) * math.cos(a)])
        cameras.append(Camera(eye, np.zeros(3), np.array([0.0, 1.0, 0.0]), fov_deg))
    return cameras


def unit_cube_normalization(vertices) -> tuple[np.ndarray, float]:
    """(center (3,), scale) such that x' = (x - center) * scale maps the bounding
    box of vertices (N, 3) into [-0.5, 0.5]^3: centred, longest side 1."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ShapeError(f"vertices must have shape (N, 3) with N >= 1, got {v.shape}")
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if not np.isfinite(extent) or extent <= 0:
        raise ShapeError(f"cannot normalise vertices with bounding-box extent {extent}")
    return (lo + hi) / 2.0, 1.0 / extent


def lighting(normals: np.ndarray, camera: Camera) -> np.ndarray:
    """Lighting factor (M,) in [0, 1] for unit normals (M, 3) that face the viewer.

    factor = clip(AMBIENT + sum_i w_i * max(0, n . l_i), 0, 1), with the light
    directions l_i of LIGHTS_CAMERA given in the camera's (right, up, back)
    frame, so every view of a shape is lit the same way. A pixel's RGB is its
    surface color times this factor.
    """
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 3:
        raise ShapeError(f"normals must have shape (M, 3), got {n.shape}")
    basis = camera.basis()
    factor = np.full(len(n), AMBIENT)
    for direction, weight in LIGHTS_CAMERA:
        world = _unit(direction) @ basis
        factor += weight * np.maximum(n @ world, 0.0)
    return np.clip(factor, 0.0, 1.0)


def _image_size(size) -> tuple[int, int]:
    """(height, width) from an int (square) or a pair, else ShapeError."""
    if isinstance(size, (int, np.integer)):
        pair = (int(size), int(size))
    else:
        try:
            pair = tuple(int(s) for s in size)
        except (TypeError, ValueError):
            raise ShapeError(f"image size must be an int or (height, width), got {size!r}") from None
        if len(pair) != 2 or any(p != s for p, s in zip(pair, size)):
            raise ShapeError(f"image size must be an int or (height, width), got {size!r}")
    if min(pair) < 1:
        raise ShapeError(f"image size must be positive, got {size!r}")
    return pair


def _as_mesh_list(meshes) -> list[TexturedMesh]:
    """A non-empty list of TexturedMesh (a single mesh is accepted too)."""
    if isinstance(meshes, TexturedMesh):
        return [meshes]
    meshes = list(meshes)
    if not meshes:
        raise ShapeError("nothing to render: no meshes")
    for m in meshes:
        if not isinstance(m, TexturedMesh):
            raise ShapeError(f"render expects TexturedMesh objects, got {type(m).__name__}")
    return meshes


class Scene:
    """The normalised, concatenated triangles of all meshes and their embree
    scene, built once and shared by every view.

    meshes: a TexturedMesh or a list of them (mesh k's faces carry part id k in `render_parts`);
    normalization: (center (3,), scale), default the unit cube of all meshes together."""

    def __init__(self, meshes, normalization=None):
        meshes = _as_mesh_list(meshes)
        self.owner = np.repeat(np.arange(len(meshes), dtype=np.int16), [len(m.faces) for m in meshes])
        self.textured = meshes[0] if len(meshes) == 1 else concatenate(meshes)
        if len(self.textured.faces) == 0:
            raise ShapeError("nothing to render: the meshes have no faces")
        if normalization is None:
            normalization = unit_cube_normalization(self.textured.vertices)
        center, scale = normalization
        center = _as_vector3(center, "normalization center")
        if not (np.isfinite(scale) and scale > 0):
            raise ShapeError(f"normalization scale must be positive, got {scale}")
        self.normalization = (center, float(scale))
        self.vertices = (np.asarray(self.textured.vertices, dtype=np.float64) - center) * float(scale)
        self.faces = np.asarray(self.textured.faces, dtype=np.int64)
        self.triangles = self.vertices[self.faces]  # (F, 3, 3)
        self.normals = _unit(
            np.cross(self.triangles[:, 1] - self.triangles[:, 0], self.triangles[:, 2] - self.triangles[:, 0])
        )
        geometry = trimesh.Trimesh(self.vertices, self.faces, process=False, validate=False)
        self.intersector = RayMeshIntersector(geometry)
        self.epsilon = RECAST_EPSILON * max(float(np.linalg.norm(np.ptp(self.vertices, axis=0))), 1e-12)

    def _hit_distance(self, faces: np.ndarray, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """Ray parameter (M,) where rays (M, 3)+(M, 3) cross the planes of faces (M,), in float64."""
        n = self.normals[faces]
        denom = np.einsum("mc,mc->m", n, directions)
        num = np.einsum("mc,mc->m", n, self.triangles[faces, 0] - origins)
        safe = np.where(np.abs(denom) > 1e-12, denom, 1e-12)
        return num / safe

    def _barycentric(self, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Barycentric coordinates (M, 3) of points (M, 3) on faces (M,), clamped into the triangle."""
        bary = trimesh.triangles.points_to_barycentric(self.triangles[faces], points)
        bary = np.clip(np.nan_to_num(bary, nan=1.0 / 3.0), 0.0, 1.0)
        return bary / np.maximum(bary.sum(1, keepdims=True), 1e-12)

    def render(self, camera: Camera, size: int | tuple[int, int] = 256, max_layers: int = 8) -> np.ndarray:
        """(H, W, 3) uint8 render from camera (see `render`)."""
        return self.render_parts(camera, size, max_layers)[0]

    def silhouette(self, camera: Camera, size: int | tuple[int, int] = 64) -> np.ndarray:
        """(H, W) bool: the pixels whose ray hits any surface (geometry only: alpha holes count as surface)."""
        height, width = _image_size(size)
        origins, directions = camera.rays(height, width)
        return self.intersector.intersects_any(origins, directions).reshape(height, width)

    def render_parts(
        self, camera: Camera, size: int | tuple[int, int] = 256, max_layers: int = 8
    ) -> tuple[np.ndarray, np.ndarray]:
        """(render (H, W, 3) uint8, part ids (H, W) int16): the index of the mesh whose opaque surface each pixel
        shows, from the same rays (-1: background, also where every surface was transparent)."""
        height, width = _image_size(size)
        max_layers = _check_layers(max_layers)
        if not isinstance(camera, Camera):
            raise ShapeError(f"camera must be a Camera, got {type(camera).__name__}")
        origins, directions = camera.rays(height, width)
        rgb = np.ones((len(origins), 3))
        ids = np.full(len(origins), -1, np.int16)
        alive = np.arange(len(origins))
        start = np.zeros(len(origins))  # ray parameter each ray is cast from
        for _ in range(max_layers):
            if alive.size == 0:
                break
            face = self.intersector.intersects_first(
                origins[alive] + start[alive, None] * directions[alive], directions[alive]
            )
            hit = face >= 0
            rays, face = alive[hit], face[hit]
            t = self._hit_distance(face, origins[rays], directions[rays])
            # A grazing hit whose plane distance comes out behind the cast start
            # still belongs there; never step backwards.
            t = np.maximum(t, start[rays])
            points = origins[rays] + t[:, None] * directions[rays]
            rgba = self.textured.color_at(face, self._barycentric(face, points))
            opaque = rgba[:, 3] >= ALPHA_CUTOFF
            shown = rays[opaque]
            normals = self.normals[face[opaque]]
            # Two-sided: the normal that faces the viewer.
            facing = np.einsum("mc,mc->m", normals, directions[shown]) > 0
            normals[facing] *= -1.0
            rgb[shown] = rgba[opaque, :3] * lighting(normals, camera)[:, None]
            ids[shown] = self.owner[face[opaque]]
            alive = rays[~opaque]
            start[alive] = t[~opaque] + self.epsilon
        # Rays still alive after max_layers transparent surfaces keep the background.
        image = np.rint(np.clip(rgb, 0.0, 1.0) * 255.0).astype(np.uint8).reshape(height, width, 3)
        return image, ids.reshape(height, width)


def _check_layers(max_layers: int) -> int:
    if int(max_layers) != max_layers or max_layers < 1:
        raise ShapeError(f"max_layers must be a positive integer, got {max_layers}")
    return int(max_layers)


def render(
    meshes: Sequence[TexturedMesh],
    camera: Camera,
    size: int | tuple[int, int] = 256,
    normalization: tuple[np.ndarray, float] | None = None,
    max_layers: int = 8,
) -> np.ndarray:
    """Render meshes together from camera into an (H, W, 3) uint8 RGB image.

    size: H = W = size, or (H, W) pixels. normalization: (center (3,), scale)
    applied to every mesh (x' = (x - center) * scale) before rendering; None
    computes `unit_cube_normalization` of all meshes together. Background is
    white. A ray that hits a surface point with alpha < 0.5 goes on past it;
    a ray examines at most max_layers surfaces and, if all were transparent,
    shows the background. Shading: surface RGB times `lighting` of the
    viewer-facing geometric face normal.
    """
    return Scene(meshes, normalization).render(camera, size, max_layers)


@dataclass(frozen=True)
class RenderOptions:
    """How result renders are made: views around the shape (`view_cameras`) and pixels per side."""

    views: int = 12
    size: int = 256

    def __post_init__(self):
        if int(self.views) < 1:
            raise ShapeError(f"views must be at least 1, got {self.views}")
        _image_size(self.size)


def render_views(
    meshes: Sequence[TexturedMesh],
    views: int = 12,
    size: int | tuple[int, int] = 256,
    normalization: tuple[np.ndarray, float] | None = None,
    max_layers: int = 8,
) -> list[np.ndarray]:
    """One (H, W, 3) uint8 render per camera of view_cameras(views), in order.

    The normalization (given, or the unit-cube one of all meshes) and the
    embree scene are computed once and shared by all views.
    """
    _image_size(size), _check_layers(max_layers)  # bad sizes fail before the scene is built
    scene = Scene(meshes, normalization)
    return [scene.render(camera, size, max_layers) for camera in view_cameras(views)]


def contact_sheet(images: list[np.ndarray], columns: int | None = None, padding: int = 4) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 images row by row into a grid.

    columns defaults to ceil(sqrt(n)); tiles are separated by `padding` white
    pixels and unused cells are white. Returns (rows*H + (rows-1)*padding,
    columns*W + (columns-1)*padding, 3) uint8.
    """
    images = [np.asarray(im) for im in images]
    if not images:
        raise ShapeError("contact_sheet needs at least one image")
    h, w = images[0].shape[:2]
    for im in images:
        if im.shape != (h, w, 3) or im.dtype != np.uint8:
            raise ShapeError(f"contact_sheet images must all be ({h}, {w}, 3) uint8, got {im.shape} {im.dtype}")
    if columns is None:
        columns = math.ceil(math.sqrt(len(images)))
    if int(columns) != columns or columns < 1:
        raise ShapeError(f"columns must be a positive integer, got {columns}")
    if int(padding) != padding or padding < 0:
        raise ShapeError(f"padding must be a non-negative integer, got {padding}")
    columns, padding = min(int(columns), len(images)), int(padding)
    rows = math.ceil(len(images) / columns)
    sheet = np.full((rows * h + (rows - 1) * padding, columns * w + (columns - 1) * padding, 3), 255, np.uint8)
    for k, im in enumerate(images):
        r, c = divmod(k, columns)
        y, x = r * (h + padding), c * (w + padding)
        sheet[y : y + h, x : x + w] = im
    return sheet
