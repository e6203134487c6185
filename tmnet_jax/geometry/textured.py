"""Textured triangle meshes: the one in-memory form that baking, export and the
renderer share, for input shapes and box representations alike.

Colors are RGBA floats in [0, 1]. Texture coordinates follow glTF / OBJ: u to
the right, v up, so texel row = (1 - v) * H. A face's color comes from, in
order of preference: its material's image at the interpolated UV (times the
material color), the interpolated vertex colors, the material color.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.mesh_io import Mesh, validate_mesh


@dataclass(frozen=True, eq=False)
class Material:
    """A material: `color` (4,) RGBA factor in [0, 1] and an optional `image`
    (H, W, 4) uint8 RGBA texture (its alpha is respected) or (H, W, 3) RGB texture (opaque)."""

    name: str = "material"
    color: np.ndarray = field(default_factory=lambda: np.ones(4))
    image: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class TexturedMesh:
    """A triangle mesh with its color sources.

    vertices (N, 3) float64; faces (F, 3) int64; uv (N, 2) per-vertex texture
    coordinates or None; vertex_colors (N, 4) float in [0, 1] or None;
    face_material (F,) int64 index into `materials`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    materials: tuple[Material, ...]
    face_material: np.ndarray
    uv: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    source: str = "<mesh>"

    def __post_init__(self):
        n, f = len(self.vertices), len(self.faces)
        if self.uv is not None and self.uv.shape != (n, 2):
            raise ShapeError(f"{self.source}: uv must have shape ({n}, 2), got {self.uv.shape}")
        if self.vertex_colors is not None and self.vertex_colors.shape != (n, 4):
            raise ShapeError(f"{self.source}: vertex colors must have shape ({n}, 4), got {self.vertex_colors.shape}")
        if self.face_material.shape != (f,):
            raise ShapeError(f"{self.source}: face_material must have shape ({f},), got {self.face_material.shape}")
        if f and (self.face_material.min() < 0 or self.face_material.max() >= len(self.materials)):
            raise ShapeError(f"{self.source}: face material index out of range")

    @property
    def mesh(self) -> Mesh:
        """The geometry alone."""
        return Mesh(self.vertices, self.faces, self.source)

    @classmethod
    def plain(cls, mesh: Mesh, color=(0.8, 0.8, 0.8, 1.0)) -> "TexturedMesh":
        """An untextured mesh with one material color."""
        return cls(
            mesh.vertices,
            mesh.faces,
            (Material("plain", np.asarray(color, float)),),
            np.zeros(len(mesh.faces), np.int64),
            source=mesh.source,
        )

    def color_at(self, face_index: np.ndarray, barycentric: np.ndarray) -> np.ndarray:
        """RGBA (M, 4) in [0, 1] at points given by face indices (M,) and barycentric coordinates (M, 3)."""
        face_index = np.asarray(face_index, dtype=np.int64)
        bary = np.asarray(barycentric, dtype=np.float64)
        out = np.empty((len(face_index), 4))
        corners = self.faces[face_index]  # (M, 3)
        material_of = self.face_material[face_index]
        for m, material in enumerate(self.materials):
            sel = np.flatnonzero(material_of == m)
            if sel.size == 0:
                continue
            if material.image is not None and self.uv is not None:
                uv = np.einsum("mk,mkc->mc", bary[sel], self.uv[corners[sel]])
                rgba = sample_bilinear(material.image, uv)
            elif self.vertex_colors is not None:
                rgba = np.einsum("mk,mkc->mc", bary[sel], self.vertex_colors[corners[sel]])
            else:
                rgba = np.ones((sel.size, 4))
            out[sel] = rgba * np.asarray(material.color, dtype=np.float64)
        return np.clip(out, 0.0, 1.0)


def concatenate(meshes: list[TexturedMesh], source: str = "<scene>") -> TexturedMesh:
    """Concatenate textured meshes into one (vertex colors / uv filled in where missing)."""
    if not meshes:
        raise ShapeError("nothing to concatenate")
    vertices, faces, face_material, materials, uv, colors = [], [], [], [], [], []
    any_uv = any(m.uv is not None for m in meshes)
    any_colors = any(m.vertex_colors is not None for m in meshes)
    v_off = 0
    for m in meshes:
        vertices.append(m.vertices)
        faces.append(m.faces + v_off)
        face_material.append(m.face_material + len(materials))
        n = len(m.vertices)
        if any_uv:
            uv.append(m.uv if m.uv is not None else np.zeros((n, 2)))
        if any_colors:
            colors.append(m.vertex_colors if m.vertex_colors is not None else np.ones((n, 4)))
        materials.extend(m.materials)
        v_off += n
    # A mesh without vertex colors gets white ones: white x material color is its old color.
    return TexturedMesh(
        np.concatenate(vertices),
        np.concatenate(faces),
        tuple(materials),
        np.concatenate(face_material),
        np.concatenate(uv) if any_uv else None,
        np.concatenate(colors) if any_colors else None,
        source,
    )


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Bilinear lookup (M, 4) RGBA in [0, 1] of a uint8/float image (H, W, 4) RGBA or (H, W, 3) RGB (alpha 1) at
    UVs (M, 2), wrapping (repeat)."""
    import cv2

    img = np.asarray(image)
    scale = 255.0 if img.dtype == np.uint8 else 1.0
    h, w = img.shape[:2]
    # Texel centers sit at integer coordinates for cv2: x = u W - 1/2, y = (1 - v) H - 1/2.
    x = np.asarray(uv[:, 0], dtype=np.float64) * w - 0.5
    y = (1.0 - np.asarray(uv[:, 1], dtype=np.float64)) * h - 0.5
    # Wrap into [0, W) x [0, H) in float64 first: float32 maps lose precision far from the origin.
    m = len(x)
    cols = 4096  # cv2 maps must be smaller than 32767 in each dimension: lay them out as rows
    rows = -(-m // cols)
    pad = rows * cols - m
    x = np.pad(np.mod(x, w), (0, pad)).astype(np.float32).reshape(rows, cols)
    y = np.pad(np.mod(y, h), (0, pad)).astype(np.float32).reshape(rows, cols)
    src = img.astype(np.float32)  # float output: no rounding to 1/255 steps
    out = cv2.remap(src, x, y, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    out = out.reshape(rows * cols, -1)[:m].astype(np.float64) / scale
    if out.shape[1] == 3:
        out = np.concatenate([out, np.ones((len(out), 1))], 1)
    return out


def validated(textured: TexturedMesh) -> TexturedMesh:
    """Check the geometry (InvalidMeshError naming the source) and return the mesh unchanged."""
    validate_mesh(textured.vertices, textured.faces, textured.source)
    return textured


def alpha_only(textured: TexturedMesh, grey: float = 0.8) -> TexturedMesh:
    """The same mesh with every colour replaced by one grey but every alpha kept: what Table 2's
    "without colour" renders show (geometry and transparency holes, no texture)."""
    materials = []
    for m in textured.materials:
        image = None
        if m.image is not None:
            image = np.full(m.image.shape[:2] + (4,), 255, np.uint8)
            if m.image.shape[-1] == 4:
                image[..., 3] = m.image[..., 3]
        alpha = float(np.asarray(m.color, np.float64).reshape(-1)[-1]) if np.size(m.color) == 4 else 1.0
        materials.append(Material(m.name, np.array([grey, grey, grey, alpha]), image))
    colors = None
    if textured.vertex_colors is not None:
        colors = np.ones_like(textured.vertex_colors)
        colors[:, 3] = textured.vertex_colors[:, 3]
    return TexturedMesh(
        textured.vertices,
        textured.faces,
        tuple(materials),
        textured.face_material,
        textured.uv,
        colors,
        textured.source,
    )
