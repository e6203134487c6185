"""Reading textured meshes with trimesh: OBJ + MTL (image textures or material
colors), vertex / face colors, GLB / glTF. Scenes keep their geometry names
(OBJ groups / objects per material, glTF nodes) so shapes can be split into parts.

A texture image an MTL names but that is missing gives a `TextureWarning`
naming it, and the material color is used.
"""

from __future__ import annotations

import os
import re
import warnings
from pathlib import Path

import numpy as np

from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry.mesh_io import exception_line, existing_file, validate_mesh
from tmnet_jax.geometry.textured import Material, TexturedMesh


class TextureWarning(UserWarning):
    """A texture could not be used (missing or unreadable image); the material color is used instead."""


_MAP_KD = re.compile(r"^\s*map_Kd\s+(.*\S)\s*$", re.IGNORECASE)


def _texture_name(argument: str) -> str:
    """The file name of an MTL `map_Kd` statement, without its options (-s 1 1 1 ...)."""
    tokens = argument.split()
    i = 0
    arity = {
        "-blendu": 1,
        "-blendv": 1,
        "-bm": 1,
        "-boost": 1,
        "-cc": 1,
        "-clamp": 1,
        "-imfchan": 1,
        "-mm": 2,
        "-o": 3,
        "-s": 3,
        "-t": 3,
        "-texres": 1,
    }
    while i < len(tokens) and tokens[i].startswith("-") and tokens[i].lower() in arity:
        i += 1 + arity[tokens[i].lower()]
    return " ".join(tokens[i:])


def _image_problem(path: Path) -> str | None:
    """Why an image file cannot be used, or None when it can."""
    from PIL import Image

    if not path.exists():
        return "not found"
    try:
        with Image.open(path) as image:
            image.load()
    except Exception as exc:  # PIL raises many types for broken files
        return f"unreadable ({type(exc).__name__})"
    return None


def unusable_obj_textures(obj_path: Path) -> list[tuple[Path, str, str]]:
    """(mtl file, image name, problem) for every `map_Kd` image of an OBJ's MTL files that is missing or unreadable."""
    missing = []
    try:
        lines = obj_path.read_text(errors="replace").splitlines()
    except OSError:
        return missing
    for line in lines:
        if not line.startswith("mtllib"):
            continue
        mtl = obj_path.parent / line[len("mtllib") :].strip()
        if not mtl.is_file():  # missing, or `mtllib` without a name (the OBJ's own folder)
            continue
        try:
            mtl_lines = mtl.read_text(errors="replace").splitlines()
        except OSError:
            continue
        for mline in mtl_lines:
            match = _MAP_KD.match(mline)
            if match:
                name = _texture_name(match.group(1)).replace("\\", "/")
                problem = _image_problem(mtl.parent / name)
                if problem is not None:
                    missing.append((mtl, name, problem))
    return missing


_IMAGE_ATTRIBUTES = (
    "image",
    "baseColorTexture",
    "metallicRoughnessTexture",
    "normalTexture",
    "occlusionTexture",
    "emissiveTexture",
)


def _drop_broken_images(geometry, source: str) -> None:
    """Replace a material's texture images that fail to decode by None (trimesh decodes them lazily, so a
    broken one would raise later, from copy()); the material color is then used."""
    from PIL import Image

    material = getattr(getattr(geometry, "visual", None), "material", None)
    for name in _IMAGE_ATTRIBUTES:
        image = getattr(material, name, None)
        if not isinstance(image, Image.Image):
            continue
        try:
            image.load()
        except Exception as exc:  # PIL raises many types for broken files
            warnings.warn(
                f"{source}: a texture of material {getattr(material, 'name', None)!r} is unreadable "
                f"({type(exc).__name__}); using the material color",
                TextureWarning,
                stacklevel=3,
            )
            try:
                setattr(material, name, None)
            except Exception:  # a material that refuses None: drop the whole visual
                geometry.visual = type(geometry.visual)()


def _pil_to_rgba(image) -> np.ndarray | None:
    if image is None:
        return None
    try:
        return np.asarray(image.convert("RGBA"), dtype=np.uint8).copy()
    except Exception:  # a broken image behaves like a missing one
        return None


def _to_float_color(color, default=(0.8, 0.8, 0.8, 1.0)) -> np.ndarray:
    if color is None:
        return np.asarray(default, dtype=np.float64)
    c = np.asarray(color, dtype=np.float64).reshape(-1)
    if c.size == 3:
        c = np.append(c, 255.0 if c.max() > 1.0 else 1.0)
    if np.asarray(color).dtype == np.uint8 or c.max() > 1.0:
        c = c / 255.0
    return np.clip(c[:4], 0.0, 1.0)


def _material_of(visual, source: str) -> tuple[Material, np.ndarray | None]:
    """Material and per-vertex UV of a trimesh TextureVisuals."""
    mat = visual.material
    name = getattr(mat, "name", None) or "material"
    uv = None if visual.uv is None else np.asarray(visual.uv, dtype=np.float64)
    image = None
    if hasattr(mat, "baseColorTexture"):  # glTF PBR material
        image = _pil_to_rgba(mat.baseColorTexture)
        color = _to_float_color(getattr(mat, "baseColorFactor", None), (1.0, 1.0, 1.0, 1.0))
    else:  # OBJ SimpleMaterial: with an image the image is the color (Kd is then usually a stand-in)
        image = _pil_to_rgba(getattr(mat, "image", None))
        color = _to_float_color(getattr(mat, "diffuse", None))
        if image is not None:
            color = np.array([1.0, 1.0, 1.0, color[3]])
    if image is not None and uv is None:
        warnings.warn(
            f"{source}: material {name!r} has a texture but the mesh has no UVs; using its color",
            TextureWarning,
            stacklevel=3,
        )
        image = None
    return Material(name, color, image), uv


def _convert(geometry, name: str, source: str) -> TexturedMesh:
    """One trimesh.Trimesh -> TexturedMesh (validated geometry)."""
    mesh = validate_mesh(geometry.vertices, geometry.faces, f"{source}#{name}" if name else source)
    n, f = len(mesh.vertices), len(geometry.faces)
    if len(mesh.faces) != f:  # validate_mesh dropped zero-area triangles: keep the visuals aligned
        geometry = geometry.copy()
        geometry.update_faces(_nondegenerate(geometry))
        f = len(geometry.faces)
    visual = geometry.visual
    kind = getattr(visual, "kind", None)
    faces = np.asarray(geometry.faces, dtype=np.int64)
    if kind == "texture" or visual.__class__.__name__ == "TextureVisuals":
        material, uv = _material_of(visual, source)
        if uv is not None and uv.shape != (n, 2):
            uv = None
        return TexturedMesh(mesh.vertices, faces, (material,), np.zeros(f, np.int64), uv=uv, source=mesh.source)
    if kind == "vertex":
        colors = _to_float_colors(visual.vertex_colors)
        return TexturedMesh(
            mesh.vertices,
            faces,
            (Material(name or "vertex_colors", np.ones(4)),),
            np.zeros(f, np.int64),
            vertex_colors=colors,
            source=mesh.source,
        )
    if kind == "face":
        colors, index = np.unique(np.asarray(visual.face_colors), axis=0, return_inverse=True)
        materials = tuple(
            Material(f"face_color_{k}", _to_float_color(c.astype(np.uint8))) for k, c in enumerate(colors)
        )
        return TexturedMesh(mesh.vertices, faces, materials, index.reshape(-1).astype(np.int64), source=mesh.source)
    return TexturedMesh(mesh.vertices, faces, (Material(name or "default"),), np.zeros(f, np.int64), source=mesh.source)


def _to_float_colors(colors) -> np.ndarray:
    c = np.asarray(colors, dtype=np.float64)
    if c.shape[1] == 3:
        c = np.concatenate([c, np.full((len(c), 1), 255.0)], 1)
    return np.clip(c / 255.0, 0.0, 1.0)


def _nondegenerate(geometry) -> np.ndarray:
    tri = np.asarray(geometry.vertices)[np.asarray(geometry.faces)]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    return area2 > 1e-18 * max(area2.max(initial=0.0), 1e-300)


def load_textured(path: str | os.PathLike, split_objects: bool = False) -> list[tuple[str, TexturedMesh]]:
    """Read a textured mesh file as [(geometry name, TexturedMesh)] in world coordinates.

    OBJ files give one geometry per material (named after it), or per object /
    group and material with `split_objects`; glTF one per node. Raises
    InvalidMeshError naming the file when it is missing, unreadable, or holds
    no usable triangle.
    """
    import trimesh

    path = existing_file(path)
    source = str(path)
    if path.suffix.lower() == ".obj":
        for mtl, name, problem in unusable_obj_textures(path):
            warnings.warn(
                f"{mtl}: texture image {name!r} {problem}; using the material color", TextureWarning, stacklevel=2
            )
    kwargs = (
        {"split_object": True, "group_material": False} if (split_objects and path.suffix.lower() == ".obj") else {}
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # trimesh's own warnings are replaced by ours
            loaded = trimesh.load(path, process=False, **kwargs)
    except Exception as exc:  # trimesh raises many exception types for unreadable files
        raise InvalidMeshError(source, f"cannot read mesh ({exception_line(exc)})") from None
    items: list[tuple[str, object]] = []
    problems = []
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            try:
                transform, geom_name = loaded.graph[node]
                geometry = loaded.geometry[geom_name]
                if not isinstance(geometry, trimesh.Trimesh) or len(geometry.faces) == 0:
                    continue
                _drop_broken_images(geometry, source)
                geometry = geometry.copy()
                geometry.apply_transform(transform)
            except Exception as exc:  # trimesh on a hostile file (a bad transform, a broken visual)
                problems.append(f"cannot use geometry {str(node)[:80]!r} ({exception_line(exc)})")
                continue
            items.append((str(node), geometry))
    elif isinstance(loaded, trimesh.Trimesh):
        _drop_broken_images(loaded, source)
        items.append((path.stem, loaded))
    out = []
    for name, geometry in items:
        try:
            out.append((name, _convert(geometry, name, source)))
        except InvalidMeshError as exc:  # an empty or degenerate sub-mesh of a valid file is skipped
            problems.append(exc.problem)
    if not out:
        raise InvalidMeshError(source, problems[0] if problems else "file holds no usable triangle mesh")
    return out
