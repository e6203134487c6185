import numpy as np
import pytest

from tmnet_jax.data.raw import load_raw_shape, part_files
from tmnet_jax.errors import InvalidMeshError
from tmnet_jax.geometry.mesh_io import load_mesh, save_mesh, triangulate_polygons, validate_mesh

QUAD_CUBE_OBJ = """v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f 1 4 3 2
f 5 6 7 8
f 1 2 6 5
f 2 3 7 6
f 3 4 8 7
f 4 1 5 8
"""


def test_obj_quads_are_triangulated(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(QUAD_CUBE_OBJ)
    mesh = load_mesh(path)
    assert mesh.faces.shape == (12, 3)
    assert mesh.source == str(path)


def test_triangulate_mixed_polygons():
    tris = triangulate_polygons([[0, 1, 2], [0, 2, 3, 4], [1, 2, 3, 4, 5]])
    assert tris.shape == (1 + 2 + 3, 3)
    with pytest.raises(InvalidMeshError, match="2 corners"):
        triangulate_polygons([[0, 1]])


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "cannot read|no triangle|empty"),
        ("this is not a mesh\n", "cannot read|no triangle|empty"),
        ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
        ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    ],
)
def test_bad_files_name_the_file(tmp_path, content, message):
    path = tmp_path / "bad.obj"
    path.write_text(content)
    with pytest.raises(InvalidMeshError, match=message) as info:
        load_mesh(path)
    assert str(path) in str(info.value)


def test_missing_file_and_folder(tmp_path):
    with pytest.raises(InvalidMeshError, match="does not exist"):
        load_mesh(tmp_path / "nope.obj")
    with pytest.raises(InvalidMeshError, match="folder"):
        load_mesh(tmp_path)


@pytest.mark.parametrize("suffix", [".obj", ".ply", ".glb", ".stl"])
def test_save_and_load_round_trip(tmp_path, suffix):
    mesh = validate_mesh(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]]), np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    )
    path = tmp_path / f"tet{suffix}"
    save_mesh(path, mesh.vertices, mesh.faces)
    back = load_mesh(path)
    assert len(back.faces) == 4
    unique = np.unique(np.round(back.vertices, 6), axis=0)  # STL stores corners per triangle
    np.testing.assert_allclose(unique, np.unique(mesh.vertices, axis=0), atol=1e-6)
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file


def test_raw_shape_folder(tmp_path):
    shape = tmp_path / "chair_0"
    shape.mkdir()
    (shape / "seat.obj").write_text(QUAD_CUBE_OBJ)
    (shape / "back.obj").write_text(QUAD_CUBE_OBJ)
    (shape / "notes.txt").write_text("ignored")
    (shape / "lamp.obj").write_text(QUAD_CUBE_OBJ)  # not a chair part: ignored
    assert set(part_files(shape, "chair")) == {"seat", "back"}
    assert set(load_raw_shape(shape, "chair")) == {"seat", "back"}
    (shape / "seat.ply").write_text("")
    with pytest.raises(InvalidMeshError, match="second mesh file"):
        part_files(shape, "chair")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InvalidMeshError, match="no part mesh"):
        part_files(empty, "chair")
