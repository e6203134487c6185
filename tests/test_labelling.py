"""Segmentation and naming of one-piece furniture (data/importers/labelling.py, geometry/segmentation.py) on
meshes built here as welded voxel surfaces: a chair whose seat, back and legs are one connected piece, a table
whose top and legs are one piece, and a leg frame joined by stretchers."""

import numpy as np
import pytest
from furniture import one_piece_chair, one_piece_table, voxel_mesh

from tmnet_jax.data.importers.labelling import LabelError, label_parts
from tmnet_jax.geometry.parts import face_components
from tmnet_jax.geometry.segmentation import face_frames, split_by_labels
from tmnet_jax.geometry.textured import TexturedMesh


def test_the_fixtures_are_one_piece():
    for mesh in (one_piece_chair(), one_piece_table(), one_piece_table(stretchers=True)):
        assert len(np.unique(face_components(mesh.vertices, mesh.faces))) == 1


def _center(mesh: TexturedMesh) -> np.ndarray:
    return 0.5 * (mesh.vertices.min(0) + mesh.vertices.max(0))


def _part(labelling, name: str) -> TexturedMesh:
    from tmnet_jax.geometry.textured import concatenate

    return concatenate([labelling.pieces[i] for i in labelling.parts[name]])


def test_a_one_piece_chair_is_cut_into_seat_back_and_four_legs():
    labelling = label_parts([one_piece_chair()], "chair")
    assert labelling.segmented
    assert set(labelling.parts) == {"seat", "back", "leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4"}
    back, seat = _part(labelling, "back"), _part(labelling, "seat")
    assert back.vertices[:, 1].min() >= 0.45 and back.vertices[:, 2].max() < 0.0  # above the seat, at the rear
    assert 0.35 < seat.vertices[:, 1].min() and seat.vertices[:, 1].max() < 0.56
    for name, (sx, sz) in {
        "leg_ver_1": (-1, 1),
        "leg_ver_2": (1, 1),
        "leg_ver_3": (-1, -1),
        "leg_ver_4": (1, -1),
    }.items():
        leg = _part(labelling, name)
        cx, _, cz = _center(leg)
        assert np.sign(cx) == sx and np.sign(cz) == sz, name  # x left to right, +z front
        assert leg.vertices[:, 1].max() <= 0.45


def test_cuts_keep_every_face_with_its_uvs_and_material():
    chair = one_piece_chair()
    labelling = label_parts([chair], "chair")
    assert sum(len(p.faces) for p in labelling.pieces) == len(chair.faces)

    def face_records(mesh: TexturedMesh) -> set:
        tri = np.round(mesh.vertices[mesh.faces], 6)
        uv = np.round(mesh.uv[mesh.faces], 6)
        names = [mesh.materials[k].name for k in mesh.face_material]
        return {(t.tobytes(), u.tobytes(), n) for t, u, n in zip(tri, uv, names)}

    cut = set().union(*(face_records(p) for p in labelling.pieces))
    assert cut == face_records(chair)
    back = _part(labelling, "back")
    assert {back.materials[k].name for k in back.face_material} == {"metal"}  # material 1 is the back's
    seat = _part(labelling, "seat")
    wood = np.array([seat.materials[k].image is not None for k in seat.face_material])
    assert wood.mean() > 0.8  # the seat is the textured wood (with the foot of the back, above the seat's top)


def test_a_one_piece_table_is_cut_into_top_and_legs():
    labelling = label_parts([one_piece_table()], "table")
    assert labelling.segmented
    assert set(labelling.parts) == {"surface", "left_leg1", "left_leg2", "right_leg1", "right_leg2"}
    top = _part(labelling, "surface")
    assert top.vertices[:, 1].min() > 0.6  # the top alone
    for name in ("left_leg1", "left_leg2"):
        assert _center(_part(labelling, name))[0] < 0
    assert _center(_part(labelling, "left_leg1"))[2] > _center(_part(labelling, "left_leg2"))[2]  # front first


def test_a_leg_frame_joined_by_stretchers_is_cut_into_quadrants():
    labelling = label_parts([one_piece_table(stretchers=True)], "table")
    legs = [name for name in labelling.parts if "leg" in name]
    assert sorted(legs) == ["left_leg1", "left_leg2", "right_leg1", "right_leg2"]
    quadrants = {(np.sign(c[0]), np.sign(c[2])) for c in (_center(_part(labelling, n)) for n in legs)}
    assert len(quadrants) == 4


def test_a_flat_model_is_no_chair():
    g = np.zeros((40, 8, 16), bool)
    g[:, :, :] = True  # a car-like block: 2 m long, 0.4 m high
    with pytest.raises(LabelError, match="too flat for a chair"):
        label_parts([voxel_mesh(g, 0.05)], "chair")


def test_a_stool_has_no_back():
    g = np.zeros((8, 10, 8), bool)
    g[3:5, 0:9, 3:5] = True
    g[:, 9:10, :] = True
    with pytest.raises(LabelError, match="no back|no seat"):
        label_parts([voxel_mesh(g, 0.05)], "chair")


def test_split_by_labels_merges_crumbs_into_their_neighbours():
    chair = one_piece_chair()
    centroids, _, areas = face_frames(chair)
    labels = (centroids[:, 1] > 0.45).astype(int)
    labels[np.argmax(centroids[:, 0] * (labels == 0))] = 2  # one stray triangle with a label of its own
    pieces = split_by_labels(chair, labels)
    smallest = min(float(face_frames(p)[2].sum()) for p in pieces)
    assert smallest > 10 * areas.min()  # no one-triangle piece
    assert sum(len(p.faces) for p in pieces) == len(chair.faces)
