"""Textured shapes on disk: a mesh file, or a folder holding one mesh file per part
(named by the category's part list, or any names), or a folder holding a single
mesh file (with its MTL and textures) whose groups or connected components are the parts."""

from __future__ import annotations

from pathlib import Path

from tmnet_jax.data.raw import MESH_SUFFIXES
from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry.parts import SplitConfig, split_into_parts
from tmnet_jax.geometry.textured import TexturedMesh, concatenate
from tmnet_jax.geometry.textured_io import load_textured


def mesh_files(folder: Path) -> list[Path]:
    """Mesh files directly inside a folder, sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def is_shape(path: Path) -> bool:
    """True for a mesh file or a folder that holds mesh files itself."""
    path = Path(path)
    return (path.is_file() and path.suffix.lower() in MESH_SUFFIXES) or (path.is_dir() and bool(mesh_files(path)))


def shapes_in(path: str | Path) -> list[Path]:
    """The shapes a path names: itself if it is a shape, else its sub-folders and mesh files that are shapes."""
    path = Path(path)
    if not path.exists():
        raise InvalidMeshError(str(path), "does not exist")
    if is_shape(path):
        return [path]
    found = sorted(p for p in path.iterdir() if is_shape(p))
    if not found:
        raise InvalidMeshError(str(path), "holds no mesh file and no shape folder")
    return found


def load_textured_shape(path: str | Path, split: SplitConfig = SplitConfig()) -> dict[str, TexturedMesh]:
    """{part name: TexturedMesh} of a shape (see the module docstring)."""
    path = Path(path)
    if not path.exists():
        raise InvalidMeshError(str(path), "does not exist")
    files = [path] if path.is_file() else mesh_files(path)
    if not files:
        raise InvalidMeshError(str(path), "holds no mesh file")
    if len(files) == 1:
        return split_into_parts(load_textured(files[0], split_objects=split.mode == "groups"), split)
    parts = {}
    for f in files:
        pieces = [m for _, m in load_textured(f)]
        parts[f.stem] = concatenate(pieces, source=str(f)) if len(pieces) > 1 else pieces[0]
    return parts


def shape_name(path: Path) -> str:
    """A shape's name: a folder's name, a mesh file's stem."""
    return path.name if path.is_dir() else path.stem


def load_shape_meshes(path: str | Path) -> list[TexturedMesh]:
    """Every mesh of a shape (a mesh file, or a folder of mesh files), as they are: no part split, for rendering
    the whole shape."""
    path = Path(path)
    files = [path] if path.is_file() else mesh_files(path) if path.is_dir() else []
    if not files:
        raise InvalidMeshError(str(path), "holds no mesh file" if path.exists() else "does not exist")
    return [m for f in files for _, m in load_textured(f)]
