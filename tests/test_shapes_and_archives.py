"""Part splitting, textured shape folders, Sweet Home 3D libraries (written by the tests) and safe extraction."""

import json
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from tmnet_jax.data.importers.sh3f import ArchiveError, extract_models, parse_properties, read_catalog, safe_member_path
from tmnet_jax.data.shapes import load_textured_shape, shapes_in
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.parts import SplitConfig, face_components, split_into_parts
from tmnet_jax.geometry.textured import TexturedMesh


def _table_pieces():
    top = TexturedMesh.plain(P.box((1.0, 0.05, 0.6), center=(0, 0.72, 0)), (0.7, 0.5, 0.3, 1))
    legs = [
        TexturedMesh.plain(P.box((0.05, 0.7, 0.05), center=(x, 0.35, z)), (0.2, 0.2, 0.2, 1))
        for x in (-0.45, 0.45)
        for z in (-0.25, 0.25)
    ]
    screw = TexturedMesh.plain(P.box((0.01, 0.01, 0.01), center=(0.46, 0.69, 0.26)))  # tiny, touches nothing big
    return top, legs, screw


def test_components_weld_uv_seams_and_merge_small_pieces():
    top, legs, screw = _table_pieces()
    from tmnet_jax.geometry.textured import concatenate

    whole = concatenate([top, *legs, screw])
    # duplicate every vertex per face (as UV seams do): welding must still find 6 components
    unwelded = TexturedMesh(
        whole.vertices[whole.faces.reshape(-1)],
        np.arange(3 * len(whole.faces)).reshape(-1, 3),
        whole.materials,
        whole.face_material,
    )
    assert len(np.unique(face_components(unwelded.vertices, unwelded.faces))) == 6
    parts = split_into_parts([("table", unwelded)])
    assert len(parts) == 5  # the screw joins its nearest piece
    assert list(parts)[0] == "part_00" and len(parts["part_00"].faces) >= len(top.faces)
    groups = split_into_parts(
        [("top", top), ("legs", legs[0]), ("legs", legs[1])], SplitConfig(mode="groups", min_area_fraction=0.0)
    )
    assert len(groups) == 2
    with pytest.raises(Exception, match="split mode"):
        split_into_parts([("x", top)], SplitConfig(mode="voxels"))


def test_shape_folders(tmp_path):
    top, legs, _ = _table_pieces()
    single = tmp_path / "shapes" / "one_file"
    export_obj({"top": top, "leg": legs[0]}, single, "table")
    per_part = tmp_path / "shapes" / "per_part"
    export_obj({"surface": top}, per_part, "surface")
    export_obj({"leg": legs[1]}, per_part, "left_leg1")
    assert [p.name for p in shapes_in(tmp_path / "shapes")] == ["one_file", "per_part"]
    assert len(load_textured_shape(single)) == 2  # components of one file
    assert set(load_textured_shape(per_part)) == {"surface", "left_leg1"}  # one file per part


def _write_library(path, model_folder="models/chair1", extra_entries=()):
    obj = (
        "mtllib c.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nv 0 1 1\nusemtl wood\n"
        "f 1 4 3 2\nf 5 6 7 8\nf 1 2 6 5\nf 2 3 7 6\nf 3 4 8 7\nf 4 1 5 8\n"
    )
    catalog = (
        "# test catalog\nid=Test\nlicense=CC-BY 4.0\n"
        "id#1=Test#chair1\nname#1=Caf\\u00e9 chair\ncategory#1=Living room\n"
        f"model#1=/{model_folder}/c.obj\ncreator#1=Someone\ntags#1=Seat, \\\n  Wood\n"
        "id#2=Test#lamp\nname#2=Lamp\ncategory#2=Lights\nmodel#2=/models/lamp/l.obj\ncreator#2=Other\n"
    )
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("PluginFurnitureCatalog.properties", catalog)
        z.writestr(f"{model_folder}/c.obj", obj)
        z.writestr(f"{model_folder}/c.mtl", "newmtl wood\nKd 0.5 0.3 0.1\n")
        z.writestr("models/lamp/l.obj", obj)
        for name, data in extra_entries:
            z.writestr(name, data)


def test_properties_parser():
    props = parse_properties("# c\n! c\na=1\nb : two words\nc=line \\\n   continued\nd=\\u00e9t\\u00e9\n")
    assert props == {"a": "1", "b": "two words", "c": "line continued", "d": "été"}


def test_read_and_extract_library(tmp_path):
    lib = tmp_path / "lib.sh3f"
    _write_library(lib)
    entries = read_catalog(lib)
    assert [(e.name, e.category, e.creator, e.license) for e in entries] == [
        ("Café chair", "Living room", "Someone", "CC-BY 4.0"),
        ("Lamp", "Lights", "Other", "CC-BY 4.0"),
    ]
    assert entries[0].tags == "Seat, Wood"
    made = extract_models(lib, tmp_path / "out", lambda e: "chair" in e.name.lower())
    assert len(made) == 1
    folder = made[0][1]
    assert (folder / "c.obj").exists() and (folder / "c.mtl").exists()
    source = json.loads((folder / "source.json").read_text())
    assert source["creator"] == "Someone" and source["license"] == "CC-BY 4.0" and source["name"] == "Café chair"
    assert len(load_textured_shape(folder)) == 1


@pytest.mark.parametrize("evil", ["models/chair1/../../../escape.txt", "/models/chair1/../../abs.txt"])
def test_archive_entries_cannot_escape(tmp_path, evil):
    lib = tmp_path / "evil.sh3f"
    _write_library(lib, extra_entries=[(evil, "gotcha")])
    with pytest.raises(ArchiveError, match="refused"):
        extract_models(lib, tmp_path / "out")
    assert not list(tmp_path.rglob("escape.txt")) and not list(tmp_path.rglob("abs.txt"))


def test_safe_member_path(tmp_path):
    assert safe_member_path("a/b.obj", tmp_path) == (tmp_path / "a" / "b.obj").resolve()
    for bad in ("/etc/passwd", "C:/x", "..\\x", "a/../../x"):
        with pytest.raises(ArchiveError):
            safe_member_path(bad, tmp_path)


def test_broken_library(tmp_path):
    (tmp_path / "x.sh3f").write_bytes(b"not a zip")
    with pytest.raises(ArchiveError, match="not a zip"):
        read_catalog(tmp_path / "x.sh3f")
    with zipfile.ZipFile(tmp_path / "y.sh3f", "w") as z:
        z.writestr("readme.txt", "hi")
    with pytest.raises(ArchiveError, match="PluginFurnitureCatalog"):
        read_catalog(tmp_path / "y.sh3f")


def _tmnet(*args):
    return subprocess.run([sys.executable, "-m", "tmnet_jax.cli", *map(str, args)], capture_output=True, text=True)


@pytest.mark.slow
def test_render_and_eval_representation_cli(tmp_path):
    top, legs, _ = _table_pieces()
    shapes = tmp_path / "shapes"
    export_obj({"top": top, **{f"leg{i}": leg for i, leg in enumerate(legs)}}, shapes / "table", "table")
    (shapes / "broken").mkdir()
    (shapes / "broken" / "b.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    result = _tmnet("render", shapes / "table", "--views", "6", "--size", "64", "--out", tmp_path / "renders")
    assert result.returncode == 0, result.stderr
    assert (
        len(list((tmp_path / "renders").glob("view_*.png"))) == 6
        and (tmp_path / "renders" / "contact_sheet.png").exists()
    )
    out = tmp_path / "report.json"
    result = _tmnet(
        "eval",
        "representation",
        shapes,
        "--json",
        out,
        "--out",
        tmp_path / "boxes",
        "--size",
        "96",
        "--l",
        "64",
        "--iterations",
        "15",
        "--quiet",
    )
    assert result.returncode == 0, result.stderr
    assert "skipped" in result.stderr and "broken" in result.stderr and "Traceback" not in result.stderr
    report = json.loads(out.read_text())
    [shape] = report["shapes"]
    assert shape["name"] == "table" and shape["num_parts"] == 5
    assert set(shape) >= {"name", "ssim", "seam", "chamfer"}
    assert shape["ssim"] > 0.9 and shape["chamfer"] < 0.01 and 0.0 <= shape["seam"] < 0.05
    # the shape's own pixels are harder to match than the whole frame with its shared background
    assert 0.5 < shape["foreground_ssim"] < shape["ssim"]
    assert report["mean_ssim"] == pytest.approx(shape["ssim"])
    assert report["mean_foreground_ssim"] == pytest.approx(shape["foreground_ssim"])
    assert report["failed"][0]["name"] == "broken"
    assert (tmp_path / "boxes" / "table" / "boxes.glb").exists() and (
        tmp_path / "boxes" / "table" / "boxes.png"
    ).exists()
