"""`tmnet data import-mesh` end to end on files written here: labelling, bad files, corrections from a labels
file (pieces, the file's own groups, skip), other axes, and the review page in a real browser."""

import json
import subprocess
import sys

import numpy as np
import pytest
from browser import dump_dom
from furniture import one_piece_chair

from tmnet_jax.cli import data_import
from tmnet_jax.data.importers import mesh_import
from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.export import export_glb, export_obj
from tmnet_jax.geometry.png import read_png_exact
from tmnet_jax.geometry.textured import Material, TexturedMesh, concatenate
from tmnet_jax.geometry.textured_io import load_textured


def tmnet(*args, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tmnet_jax.cli", *map(str, args)], capture_output=True, text=True, timeout=600, cwd=cwd
    )


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    """A folder of models: a one-piece chair (OBJ, textured), the same chair in a sub-folder (a repeated stem), a
    file that is not a mesh and an empty PLY."""
    root = tmp_path_factory.mktemp("models")
    export_obj({"chair": one_piece_chair()}, root, stem="chair")
    export_obj({"chair": one_piece_chair()}, root / "more", stem="chair")
    (root / "broken.obj").write_text("this is not an OBJ file\nf 1 2 3\n")
    (root / "empty.ply").write_bytes(b"")
    return root


def test_a_folder_of_models_is_imported_and_bad_files_are_skipped(inputs, tmp_path):
    raw = tmp_path / "raw"
    done = tmnet("data", "import-mesh", inputs, "--category", "chair", "--out", raw, "--review")
    assert done.returncode == 0, done.stderr
    report = json.loads((raw / "import_mesh_chair.json").read_text())
    names = sorted(i["name"] for i in report["imported"])
    assert len(names) == 2 and len(set(names)) == 2  # the repeated stem gets its folders' names
    skipped = {s["name"]: s["reason"] for s in report["skipped"]}
    assert set(skipped) == {"broken", "empty"}
    for name in skipped:
        line = next(x for x in done.stderr.splitlines() if x.startswith(f"tmnet: skipped {inputs / name}"))
        assert len(line) < 400
    labels = json.loads((raw / names[0] / "labels.json").read_text())
    assert labels["segmented"] and labels["method"] == "rules" and labels["corrections"] == {}
    parts = load_textured_shape(raw / names[0])
    assert {"seat", "back", "leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4"} == set(parts)
    every = np.concatenate([m.vertices for m in parts.values()])
    assert every[:, 1].max() - every[:, 1].min() == pytest.approx(0.9, abs=1e-5)  # the chair default height
    # the pieces of a part are the objects p00.. of its OBJ, the numbers of labels.json and the review page
    for part, pieces in labels["parts"].items():
        objects = [line[2:] for line in (raw / names[0] / f"{part}.obj").read_text().splitlines() if line[:2] == "o "]
        assert objects == [f"p{i:02d}" for i in pieces]
    seat = parts["seat"]
    assert any(seat.materials[k].image is not None for k in np.unique(seat.face_material))
    page = (raw / "review.html").read_text()
    for name in names:
        assert f'data-shape="{name}"' in page
        image = read_png_exact(raw / ".review" / f"{name}.png", 3)
        assert image.shape[1] > 2.5 * image.shape[0]  # three views side by side


def test_corrections_rename_pieces_and_skip_shapes(inputs, tmp_path):
    raw = tmp_path / "raw"
    assert tmnet("data", "import-mesh", inputs, "--category", "chair", "--out", raw).returncode == 0
    first, second = sorted(json.loads((raw / "import_mesh_chair.json").read_text())["imported"], key=str)
    labels = json.loads((raw / first["name"] / "labels.json").read_text())
    leg = labels["parts"]["leg_ver_1"][0]
    corrections = tmp_path / "labels.json"
    corrections.write_text(json.dumps({first["name"]: {f"p{leg:02d}": "hand_1"}, second["name"]: "skip"}))
    done = tmnet("data", "import-mesh", inputs, "--category", "chair", "--out", raw, "--labels-from", corrections)
    assert done.returncode == 0, done.stderr
    labels = json.loads((raw / first["name"] / "labels.json").read_text())
    assert labels["method"] == "rules, corrected" and labels["parts"]["hand_1"] == [leg]
    assert labels["corrections"] == {f"p{leg:02d}": "hand_1"}
    assert not (raw / second["name"]).exists()  # skipped now, and its earlier import removed
    reason = next(
        s["reason"]
        for s in json.loads((raw / "import_mesh_chair.json").read_text())["skipped"]
        if s["name"] == second["name"]
    )
    assert "skip" in reason and "removed" in reason


def test_a_bad_labels_file_stops_before_any_work(inputs, tmp_path):
    for text, problem in (("{not json", "not a readable JSON"), ('{"chair": {"p00": "wing"}}', "not a chair part")):
        labels = tmp_path / "labels.json"
        labels.write_text(text)
        done = tmnet(
            "data", "import-mesh", inputs, "--category", "chair", "--out", tmp_path / "raw", "--labels-from", labels
        )
        assert done.returncode == 2 and problem in done.stderr and str(labels) in done.stderr
        assert len(done.stderr.strip().splitlines()) == 1
        assert not (tmp_path / "raw").exists()


def test_a_correction_naming_an_unknown_piece_skips_the_shape(inputs, tmp_path):
    report = mesh_import.import_meshes(
        [inputs / "chair.obj"], "chair", tmp_path / "raw", corrections={"chair": {"p99": "seat"}}
    )
    assert report["imported"] == [] and "names piece p99" in report["skipped"][0]["reason"]


def _box(lo, hi) -> TexturedMesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return TexturedMesh.plain(P.box(hi - lo, center=(lo + hi) / 2), (0.6, 0.4, 0.2, 1))


def _shared_material_obj(parts: dict, folder) -> None:
    """The parts as objects of one OBJ that all use one material (as Blender writes a model of one wood)."""
    lines, offset = ["mtllib model.mtl"], 1
    for name, mesh in parts.items():
        lines += [f"o {name}"] + [f"v {x} {y} {z}" for x, y, z in mesh.vertices] + ["usemtl Wood"]
        lines += [f"f {a + offset} {b + offset} {c + offset}" for a, b, c in mesh.faces]
        offset += len(mesh.vertices)
    folder.mkdir()
    (folder / "model.obj").write_text("\n".join(lines) + "\n")
    (folder / "model.mtl").write_text("newmtl Wood\nKd 0.6 0.4 0.2\n")


@pytest.mark.parametrize("kind", ["glb", "obj", "obj with one material"])
def test_a_labels_file_can_name_the_groups_of_a_file(tmp_path, kind):
    parts = {
        "Cushion": _box((-0.2, 0.42, -0.2), (0.2, 0.47, 0.2)),
        "Backrest": _box((-0.2, 0.47, -0.2), (0.2, 0.9, -0.16)),
        "Frame": concatenate([_box((x, 0, z), (x + 0.03, 0.42, z + 0.03)) for x in (-0.2, 0.17) for z in (-0.2, 0.17)]),
    }
    if kind == "glb":
        export_glb(parts, tmp_path / "in" / "model.glb")
    elif kind == "obj":
        export_obj(parts, tmp_path / "in", stem="model")
    else:
        _shared_material_obj(parts, tmp_path / "in")
    fix = {"model": {"Cushion": "seat", "Backrest": "back", "Frame": "leg_ver_1"}}
    report = mesh_import.import_meshes([tmp_path / "in"], "chair", tmp_path / "raw", corrections=fix)
    assert report["skipped"] == []
    labels = json.loads((tmp_path / "raw" / "model" / "labels.json").read_text())
    assert labels["method"] == "labels file" and set(labels["parts"]) == {"seat", "back", "leg_ver_1"}
    loaded = load_textured_shape(tmp_path / "raw" / "model")
    assert loaded["back"].vertices[:, 1].min() > 0.45 and loaded["leg_ver_1"].vertices[:, 1].max() < 0.45
    wrong = {"model": {"Armrest": "hand_1"}}
    report = mesh_import.import_meshes([tmp_path / "in"], "chair", tmp_path / "raw2", corrections=wrong)
    assert "'Armrest'" in report["skipped"][0]["reason"] and "Backrest" in report["skipped"][0]["reason"]


def test_a_z_up_file_imports_like_the_y_up_one(tmp_path):
    chair = one_piece_chair()
    x, y, z = chair.vertices.T
    z_up = TexturedMesh(np.stack([x, -z, y], 1), chair.faces, chair.materials, chair.face_material, chair.uv)
    export_obj({"chair": chair}, tmp_path / "y", stem="chair")
    export_obj({"chair": z_up}, tmp_path / "z", stem="chair")
    mesh_import.import_meshes([tmp_path / "y"], "chair", tmp_path / "ry")
    mesh_import.import_meshes([tmp_path / "z"], "chair", tmp_path / "rz", up="z", front="-y")
    a = json.loads((tmp_path / "ry" / "chair" / "labels.json").read_text())
    b = json.loads((tmp_path / "rz" / "chair" / "labels.json").read_text())
    assert a["parts"] == b["parts"]
    with pytest.raises(Exception, match="different axes"):
        mesh_import.orientation("z", "-z")


def test_the_cli_axis_names_are_the_importers():
    assert data_import.UP_AXES == mesh_import.UP_AXES and data_import.FRONT_AXES == mesh_import.FRONT_AXES


def test_a_part_keeps_every_material_through_export(tmp_path):
    image = np.zeros((4, 4, 4), np.uint8)
    image[..., 1], image[..., 3] = 180, 255
    a = TexturedMesh(*_quad(0.0), (Material("leaf", np.ones(4), image),), np.zeros(2, np.int64), uv=_quad_uv())
    b = TexturedMesh(*_quad(1.0), (Material("red", np.array([0.9, 0.1, 0.1, 1.0])),), np.zeros(2, np.int64))
    export_obj({"part": concatenate([a, b])}, tmp_path, stem="part")
    loaded = concatenate([m for _, m in load_textured(tmp_path / "part.obj")])
    colours = {tuple(np.round(loaded.materials[k].color[:3], 2)) for k in np.unique(loaded.face_material)}
    assert (0.9, 0.1, 0.1) in colours
    textured = [loaded.materials[k] for k in np.unique(loaded.face_material) if loaded.materials[k].image is not None]
    assert len(textured) == 1 and textured[0].image[..., 1].max() == 180


def _quad(x: float):
    return np.array([[x, 0, 0], [x + 1, 0, 0], [x + 1, 1, 0], [x, 1, 0]], float), np.array([[0, 1, 2], [0, 2, 3]])


def _quad_uv():
    return np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)


HARNESS = """
<pre id="result"></pre>
<script>
document.addEventListener('DOMContentLoaded', () => {
  const cards = document.querySelectorAll('section.shape');
  const select = cards[0].querySelector('select');
  select.value = select.dataset.rule === 'back' ? 'seat' : 'back';
  select.dispatchEvent(new Event('change', {bubbles: true}));
  cards[1].querySelector('input.skip').checked = true;
  cards[1].querySelector('input.skip').dispatchEvent(new Event('change', {bubbles: true}));
  document.getElementById('result').textContent = JSON.stringify(
    {corrections: corrections(), count: document.getElementById('count').textContent, piece: select.dataset.piece,
     value: select.value});
});
</script>
"""


def test_the_review_page_writes_the_corrections_in_a_browser(inputs, tmp_path):
    raw = tmp_path / "raw"
    mesh_import.import_meshes([inputs], "chair", raw, review=True)
    page = (raw / "review.html").read_text()
    harness = raw / "harness.html"
    harness.write_text(page.replace("</body>", HARNESS + "</body>"))
    dom = dump_dom(harness.as_uri(), tmp_path / "profile", budget_ms=5000)
    text = dom.split('<pre id="result">', 1)[1].split("</pre>", 1)[0]
    result = json.loads(text.replace("&quot;", '"').replace("&amp;", "&"))
    names = [c.split('"', 1)[0] for c in page.split('data-shape="')[1:]]
    assert result["corrections"] == {names[0]: {result["piece"]: result["value"]}, names[1]: "skip"}
    assert result["count"].startswith("2 shape(s)")
    # what the page downloads is a labels file the next import takes
    labels = tmp_path / "labels.json"
    labels.write_text(json.dumps(result["corrections"]))
    fixed = mesh_import.import_meshes([inputs], "chair", raw, corrections=mesh_import.read_corrections(labels, "chair"))
    assert [i["name"] for i in fixed["imported"]] == [names[0]]
    assert json.loads((raw / names[0] / "labels.json").read_text())["corrections"] == result["corrections"][names[0]]
