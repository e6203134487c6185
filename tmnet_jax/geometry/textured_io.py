"""Reading textured meshes with trimesh: OBJ + MTL (image textures or material
colors), vertex / face colors, GLB / glTF. Scenes keep their geometry names
(OBJ groups / objects per material, glTF nodes) so shapes can be split into parts.

An MTL's texture is looked for where it points (relative to the MTL, or an
absolute path; `\\` is read as a folder separator), then by its file name in the
MTL's folder and in the model's folder (`texture_candidates`). A texture image
found nowhere gives a `TextureWarning` naming the MTL, the reference and where it
was looked for, and the material color is used.
"""

from __future__ import annotations

import os
import re
import warnings
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Mapping

import numpy as np

from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry.mesh_io import exception_line, existing_file, validate_mesh
from tmnet_jax.geometry.textured import Material, TexturedMesh


class TextureWarning(UserWarning):
    """A texture could not be used (missing or unreadable image); the material color is used instead."""


_MAP_KD = re.compile(r"^\s*map_Kd\s+(.*\S)\s*$", re.IGNORECASE)


def _texture_name(argument: str) -> str:
    """The file name of an MTL `map_Kd` statement, without its options (-s 1 1 1 ...)."""
    return _split_options(argument)[1]


def _split_options(argument: str) -> tuple[list[str], str]:
    """(option tokens, file name) of an MTL `map_Kd` argument."""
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
    return tokens[:i], " ".join(tokens[i:])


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


# A Windows drive (C:\\tex\\x.jpg): no path on other systems, where only the file name can be looked for.
_DRIVE = re.compile(r"^[A-Za-z]:")


def _map_kd_arguments(text: str) -> list[str]:
    """The arguments of an MTL text's `map_Kd` statements, as written (options included)."""
    return [match.group(1) for line in text.splitlines() if (match := _MAP_KD.match(line))]


def mtl_texture_references(text: str) -> list[str]:
    """The texture references of an MTL text's `map_Kd` statements, as written without their options."""
    return [_texture_name(argument) for argument in _map_kd_arguments(text)]


def rewrite_mtl_textures(text: str, names: Mapping[str, str]) -> str:
    """MTL text with each `map_Kd` file name found in `names` replaced by its value; the statement's options and
    every other line are kept as they are."""
    lines = text.splitlines(keepends=True)
    for k, line in enumerate(lines):
        if not (match := _MAP_KD.match(line)):
            continue
        options, name = _split_options(match.group(1))
        if (new := names.get(name, name)) != name:
            lines[k] = line[: match.start(1)] + " ".join([*options, new]) + line[match.end(1) :]
    return "".join(lines)


def texture_file_name(reference: str) -> str:
    """The file name a texture reference ends with, whatever its separators (`/`, `\\`) or drive."""
    return PurePosixPath(_DRIVE.sub("", reference.strip().replace("\\", "/"))).name


def texture_candidates(mtl: Path, reference: str, model_folder: Path) -> list[Path]:
    """Where a texture reference of an MTL file is looked for, in order: as written (relative to the MTL's folder,
    or absolute; `\\` read as `/`), then its file name in the MTL's folder and in the model's folder."""
    name = reference.strip().replace("\\", "/")
    out = [mtl.parent / name] if name and (os.name == "nt" or not _DRIVE.match(name)) else []
    # exporters often write a path on the author's machine and ship the image next to the model
    if base := texture_file_name(name):
        out += [mtl.parent / base, model_folder / base]
    return list(dict.fromkeys(out))


def _is_file(path: Path) -> bool:
    """Whether `path` is a regular file (symlinks followed); False for folders, devices, FIFOs and names the system
    refuses (too long, a NUL byte)."""
    try:
        return path.is_file()
    except (OSError, ValueError):
        return False


@dataclass(frozen=True)
class _Texture:
    """One `map_Kd` of an OBJ's MTL: `argument` as written (what trimesh asks its resolver for), `reference`
    without options, the paths `looked` at in order and the first regular file among them (or None)."""

    mtl: Path
    argument: str
    reference: str
    looked: tuple[Path, ...]
    found: Path | None


def _within(path: Path, folder: Path) -> bool:
    """Whether `path`, symlinks resolved, lies inside `folder`."""
    try:
        return path.resolve().is_relative_to(folder.resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a name the system refuses
        return False


def _obj_mtls(obj_path: Path) -> tuple[list[tuple[str, Path]], list[str]]:
    """([(name as written, file)] of the MTL files an OBJ names (`mtllib`) inside its folder, [why each other one is
    not read: missing, or outside the folder]). As in trimesh, an MTL outside is not read: a model's own files stay
    in its folder, so the references of a model extracted from an archive (see data/importers/sh3f.py) never reach the
    user's other files."""
    try:
        lines = obj_path.read_text(errors="replace").splitlines()
    except OSError:
        return [], []
    usable, problems = [], []
    for name in (line[len("mtllib") :].strip() for line in lines if line.startswith("mtllib")):
        path = obj_path.parent / name
        if not name:  # `mtllib` without a name
            continue
        if not _is_file(path):
            problems.append(f"material file {name!r} not found")
        elif not _within(path, obj_path.parent):
            problems.append(f"material file {name!r} is outside the OBJ's folder and is not read")
        else:
            usable.append((name, path))
    return usable, problems


def _obj_textures(obj_path: Path, mtls: list[tuple[str, Path]]) -> list[_Texture]:
    """The `map_Kd` textures of an OBJ's MTL files (`_obj_mtls`), each looked up (texture_candidates)."""
    out: list[_Texture] = []
    for _, mtl in mtls:
        try:
            text = mtl.read_text(errors="replace")
        except OSError:
            continue
        for argument in _map_kd_arguments(text):
            reference = _texture_name(argument)
            looked = tuple(texture_candidates(mtl, reference, obj_path.parent))
            out.append(_Texture(mtl, argument, reference, looked, next((p for p in looked if _is_file(p)), None)))
    return out


def _texture_problem(texture: _Texture) -> str | None:
    """Why a texture cannot be used (not found: naming where it was looked for; unreadable), or None."""
    if not texture.looked:
        return "names no file"
    if texture.found is None:
        return f"not found (looked for {', '.join(str(p) for p in texture.looked)})"
    return _image_problem(texture.found)


def unusable_obj_textures(obj_path: Path) -> list[tuple[Path, str, str]]:
    """(mtl file, texture reference, problem) for every `map_Kd` image of an OBJ's MTL files that is missing or
    unreadable; a missing one's problem names the paths looked at (texture_candidates)."""
    textures = _obj_textures(obj_path, _obj_mtls(obj_path)[0])
    return [(t.mtl, t.reference, p) for t in textures if (p := _texture_problem(t)) is not None]


def _obj_resolver(obj_path: Path, mtls: list[tuple[str, Path]], textures: list[_Texture]):
    """trimesh's resolver for an OBJ, answering its `mtllib` names (`_obj_mtls`) and each `map_Kd` argument with the
    file found for it (trimesh alone looks for textures only in the OBJ's folder, never follows `..` or an absolute
    path, and keeps the options in the name)."""
    from trimesh.resolvers import FilePathResolver

    found = dict(reversed(mtls))  # the first of equal names wins
    for texture in textures:
        if texture.found is not None:
            found.setdefault(texture.argument.strip(), texture.found)

    class TextureResolver(FilePathResolver):
        def get(self, name):
            """The bytes of the file found for an MTL or texture name; anything else as trimesh finds it."""
            path = found.get(name.strip()) if isinstance(name, str) else None
            return path.read_bytes() if path is not None else super().get(name)

    return TextureResolver(str(obj_path))


@dataclass(eq=False)  # compared by identity (the bounds are arrays)
class _Run:
    """A run of an OBJ's faces under one `o` / `g` statement (and `usemtl`): its name, triangle count and the
    bounding box (lo, hi) of the vertices it uses."""

    name: str | None
    triangles: int = 0
    lo: np.ndarray | None = None
    hi: np.ndarray | None = None


def _obj_runs(path: Path, at_materials: bool) -> list[_Run]:
    """The runs of an OBJ's faces in file order: a run starts at each `o` or `g` statement (name None for faces
    before any) and, with at_materials, at each `usemtl`; an n-gon counts n - 2 triangles."""
    vertices: list[list[float]] = []
    runs = [_Run(None)]
    with open(path, errors="replace") as fh:
        for line in fh:
            if line.startswith("v "):
                vertices.append([float(x) for x in line.split()[1:4]])
            elif line.startswith(("o ", "g ")):
                runs.append(_Run(line[2:].strip() or None))
            elif at_materials and line.startswith("usemtl"):
                runs.append(_Run(runs[-1].name))
            elif line.startswith("f "):
                corners = [int(token.split("/")[0]) for token in line.split()[1:]]
                points = np.array([vertices[k - 1 if k > 0 else len(vertices) + k] for k in corners])
                run = runs[-1]
                run.triangles += max(len(corners) - 2, 0)
                run.lo = points.min(0) if run.lo is None else np.minimum(run.lo, points.min(0))
                run.hi = points.max(0) if run.hi is None else np.maximum(run.hi, points.max(0))
    return [run for run in runs if run.triangles]


def _named_like_the_file(path: Path, items: list[tuple[str, object]]) -> list[tuple[str, object]]:
    """OBJ geometries split by object renamed after their `o` / `g` statements: trimesh names them all after the
    first one (Seat, Seat_1, ...), and orders them by material. trimesh splits at objects and groups, and sometimes
    at materials too; each geometry takes the name of the run with its triangle count and bounding box. Left as
    they are when that does not match one to one, or the file cannot be read that way."""
    try:
        for at_materials in (True, False):
            runs = _obj_runs(path, at_materials)
            if len(runs) != len(items):
                continue
            names, free = [], list(runs)
            for _, geometry in items:
                used = geometry.vertices[geometry.faces.reshape(-1)]  # trimesh may keep unused vertices
                lo, hi = used.min(0), used.max(0)
                scale = 1e-6 * (float(np.abs(hi - lo).max()) + 1.0)
                match = next(
                    (r for r in free if r.triangles == len(geometry.faces) and np.allclose(r.lo, lo, atol=scale)
                     and np.allclose(r.hi, hi, atol=scale)),
                    None,
                )  # fmt: skip
                if match is None:
                    break
                free.remove(match)
                names.append(match.name)
            else:
                return [(name or default, g) for name, (default, g) in zip(names, items)]
    except (ValueError, IndexError, OSError):  # a file trimesh read but this simple reading cannot: trimesh's names
        return items
    return items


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
    resolver = None
    if path.suffix.lower() == ".obj":
        mtls, problems = _obj_mtls(path)
        for problem in problems:
            warnings.warn(f"{path}: {problem}; its materials are lost", TextureWarning, stacklevel=2)
        textures = _obj_textures(path, mtls)
        for texture in textures:
            if (problem := _texture_problem(texture)) is not None:
                warnings.warn(
                    f"{texture.mtl}: texture image {texture.reference!r} {problem}; using the material color",
                    TextureWarning,
                    stacklevel=2,
                )
        resolver = _obj_resolver(path, mtls, textures)
    kwargs = (
        {"split_object": True, "group_material": False} if (split_objects and path.suffix.lower() == ".obj") else {}
    )
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # trimesh's own warnings are replaced by ours
            loaded = trimesh.load(path, process=False, resolver=resolver, **kwargs)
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
    if split_objects and path.suffix.lower() == ".obj":
        items = _named_like_the_file(path, items)
    out = []
    for name, geometry in items:
        try:
            out.append((name, _convert(geometry, name, source)))
        except InvalidMeshError as exc:  # an empty or degenerate sub-mesh of a valid file is skipped
            problems.append(exc.problem)
    if not out:
        raise InvalidMeshError(source, problems[0] if problems else "file holds no usable triangle mesh")
    return out
