"""import-sh3f on a library written by the test: a chair and a table made of separate pieces, a stool, a lamp."""

import json
import zipfile

import numpy as np
import pytest

from tmnet_jax.data.importers.labelling import LabelError, Piece, label_chair
from tmnet_jax.data.importers.sh3f_import import import_sh3f
from tmnet_jax.data.procedural.builtin import round_table, slatted_armchair
from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.textured import TexturedMesh


def _model_files(parts: dict, tmp_path, stem: str) -> dict[str, bytes]:
    """One OBJ (+ MTL) holding all pieces of a model, as archive files."""
    folder = tmp_path / stem
    export_obj({name: TexturedMesh.plain(m, (0.5, 0.3, 0.2, 1)) for name, m in parts.items()}, folder, stem)
    return {p.name: p.read_bytes() for p in folder.iterdir()}


def _library(tmp_path) -> str:
    _, chair = slatted_armchair()
    # scale to centimetres and shift, as Sweet Home 3D models are
    chair = {k: type(m)(m.vertices * 100 + [30, 0, -20], m.faces, k) for k, m in chair.items()}
    _, table = round_table()
    stool = {"seat": P.cylinder(0.18, 0.04, center=(0, 0.6, 0)), "leg": P.cylinder(0.02, 0.58, center=(0, 0.29, 0))}
    models = {
        "chair1": ("Dining chair", chair),
        "table1": ("Round table", table),
        "stool1": ("Bar stool", stool),
        "lamp1": ("Lamp", {"shade": P.cylinder(0.2, 0.3)}),
    }
    catalog = ["id=Test", "license=CC-BY 4.0", "height#1=85.0"]  # the chair's catalog height in cm
    path = tmp_path / "furniture.sh3f"
    with zipfile.ZipFile(path, "w") as z:
        for k, (folder, (name, parts)) in enumerate(models.items(), start=1):
            for filename, data in _model_files(parts, tmp_path, folder).items():
                z.writestr(f"models/{folder}/{filename}", data)
            catalog += [
                f"id#{k}=Test#{folder}",
                f"name#{k}={name}",
                f"category#{k}=Living room",
                f"model#{k}=/models/{folder}/{folder}.obj",
                f"creator#{k}=Maker {k}",
            ]
        z.writestr("PluginFurnitureCatalog.properties", "\n".join(catalog) + "\n")
    return path


def test_import_names_chair_parts(tmp_path):
    report = import_sh3f(_library(tmp_path), "chair", tmp_path / "raw")
    assert [i["name"] for i in report["imported"]] == ["Dining chair"]  # the stool has no back; lamps are no chairs
    folder = tmp_path / "raw" / report["imported"][0]["folder"]
    labels = json.loads((folder / "labels.json").read_text())["parts"]
    assert set(labels) == {"back", "seat", "leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4", "hand_1", "hand_2"}
    parts = load_textured_shape(folder)
    seat_center = parts["seat"].vertices.mean(0)
    assert (
        parts["back"].vertices[:, 2].mean() < seat_center[2]
        and parts["back"].vertices[:, 1].min() > seat_center[1] - 10
    )
    fl = parts["leg_ver_1"].vertices.mean(0)
    assert fl[0] < seat_center[0] and fl[2] > seat_center[2]  # front-left
    assert parts["hand_1"].vertices[:, 0].mean() < seat_center[0] < parts["hand_2"].vertices[:, 0].mean()
    # brought to metres: the catalog height, centred in x and z, on the floor, proportions kept
    every = np.concatenate([m.vertices for m in parts.values()])
    lo, hi = every.min(0), every.max(0)
    assert hi[1] - lo[1] == pytest.approx(0.85) and lo[1] == pytest.approx(0.0, abs=1e-9)
    assert lo[0] + hi[0] == pytest.approx(0.0, abs=1e-9) and lo[2] + hi[2] == pytest.approx(0.0, abs=1e-9)
    _, original = slatted_armchair()
    o = np.concatenate([m.vertices for m in original.values()])
    o_extent, extent = o.max(0) - o.min(0), hi - lo
    np.testing.assert_allclose(extent / extent[1], o_extent / o_extent[1], rtol=1e-5)  # OBJ text precision
    source = json.loads((folder / "source.json").read_text())
    assert source["name"] == "Dining chair" and source["creator"] == "Maker 1" and source["license"] == "CC-BY 4.0"


def test_import_names_table_parts(tmp_path):
    report = import_sh3f(_library(tmp_path), "table", tmp_path / "raw")
    assert [i["name"] for i in report["imported"]] == ["Round table"]
    labels = json.loads((tmp_path / "raw" / report["imported"][0]["folder"] / "labels.json").read_text())["parts"]
    assert set(labels) == {"surface", "left_leg1", "left_leg2", "right_leg1", "right_leg2"}
    parts = load_textured_shape(tmp_path / "raw" / report["imported"][0]["folder"])
    every = np.concatenate([m.vertices for m in parts.values()])
    assert every[:, 1].max() - every[:, 1].min() == pytest.approx(0.75)  # no catalog height: the table default


def test_chair_without_back_is_refused():
    seat = Piece((0,), np.array([-0.2, 0.4, -0.2]), np.array([0.2, 0.45, 0.2]), 0.2)
    leg = Piece((1,), np.array([-0.02, 0.0, -0.02]), np.array([0.02, 0.4, 0.02]), 0.03)
    with pytest.raises(LabelError, match="no seat"):  # a stool: the seat is its top, not at mid-height
        label_chair([seat, leg])
    pole = Piece((2,), np.array([-0.01, 0.0, 0.25]), np.array([0.01, 0.9, 0.27]), 0.05)  # tall, but in front
    with pytest.raises(LabelError, match="no back"):
        label_chair([seat, leg, pole])


def test_zip_slip_in_a_model_folder_is_refused(tmp_path):
    lib = _library(tmp_path)
    with zipfile.ZipFile(lib, "a") as z:
        z.writestr("models/chair1/../../../outside.txt", "x")
    report = import_sh3f(lib, "chair", tmp_path / "raw")
    assert report["imported"] == []  # the model with the bad entry is skipped, the run goes on
    assert "refused" in report["skipped"][0]["reason"] and report["skipped"][0]["name"] == "Dining chair"
    assert not list(tmp_path.parent.rglob("outside.txt"))
