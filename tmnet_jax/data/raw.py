"""The raw shape format: a folder per shape holding one mesh file per semantic part,
named after the category's part list (`back.obj`, `seat.obj`, `leg_ver_1.obj` ...).
Any mesh format trimesh reads works (OBJ, PLY, GLB, glTF, OFF, STL)."""

from __future__ import annotations

from pathlib import Path

from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry.categories import CATEGORIES, get_category
from tmnet_jax.geometry.mesh_io import Mesh, load_mesh
from tmnet_jax.geometry.textured import TexturedMesh, concatenate
from tmnet_jax.geometry.textured_io import load_textured

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


def part_files(folder: str | Path, category: str) -> dict[str, Path]:
    """{part name: mesh file} found in a shape folder (parts of the category only).

    Raises InvalidMeshError when the folder is missing, holds no part of the
    category, or holds two files for one part.
    """
    folder = Path(folder)
    cat = get_category(category)
    if not folder.is_dir():
        raise InvalidMeshError(str(folder), "shape folder does not exist")
    found: dict[str, Path] = {}
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() in MESH_SUFFIXES and path.stem in cat.parts:
            if path.stem in found:
                raise InvalidMeshError(
                    str(path), f"second mesh file for part {path.stem!r} (first: {found[path.stem].name})"
                )
            found[path.stem] = path
    if not found:
        if other := _other_category(folder, cat.name):
            raise InvalidMeshError(str(folder), f"a {other} shape (its files are {other} parts), not a {cat.name}")
        raise InvalidMeshError(
            str(folder), f"no part mesh found; expected files named after the {cat.name} parts: {', '.join(cat.parts)}"
        )
    return found


def _other_category(folder: Path, category: str) -> str | None:
    """The category whose part names most of a folder's mesh files carry, when it is not `category`."""
    stems = {p.stem for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES}
    counts = {name: len(stems & set(cat.parts)) for name, cat in CATEGORIES.items() if name != category}
    best = max(counts, key=counts.get, default=None)
    return best if best is not None and counts[best] > 0 else None


def load_raw_shape(folder: str | Path, category: str) -> dict[str, Mesh]:
    """Load every part mesh of a raw shape folder: {part name: Mesh}."""
    return {part: load_mesh(path) for part, path in part_files(folder, category).items()}


def load_raw_textured(folder: str | Path, category: str) -> dict[str, TexturedMesh]:
    """Every part of a raw shape folder with its textures: {part name: TexturedMesh}, in the category's part
    order (a file holding several meshes becomes one)."""
    cat = get_category(category)
    parts = {}
    for part, path in sorted(part_files(folder, cat.name).items(), key=lambda kv: cat.part_index(kv[0])):
        pieces = [m for _, m in load_textured(path)]
        parts[part] = concatenate(pieces, source=str(path)) if len(pieces) > 1 else pieces[0]
    return parts
