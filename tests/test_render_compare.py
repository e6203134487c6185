"""Table 2's render protocol: alpha-only renders, shape-against-reference SSIM, `tmnet eval meshes`."""

import json

import numpy as np
import pytest

from tmnet_jax.cli import main
from tmnet_jax.data.procedural.uv_primitives import box
from tmnet_jax.eval.render_compare import RenderProtocol, compare_to_reference
from tmnet_jax.geometry.export import export_obj
from tmnet_jax.geometry.textured import Material, TexturedMesh, alpha_only

SMALL = RenderProtocol(views=3, size=48)


def textured_box(extents, rgb, holes: bool = False, center=(0.0, 0.0, 0.0)) -> TexturedMesh:
    """A box with a striped RGBA texture of base colour `rgb`; holes: every other stripe transparent."""
    v, f, uv = box(extents, center, tile=0.5)
    image = np.zeros((16, 16, 4), np.uint8)
    image[..., :3] = rgb
    image[::4, :, :3] //= 2  # stripes, so that the colour renders have structure
    image[..., 3] = 255
    if holes:
        image[:, ::2, 3] = 0
    return TexturedMesh(v, f, (Material("m", np.ones(4), image),), np.zeros(len(f), np.int64), uv=uv)


def test_alpha_only_greys_every_colour_and_keeps_alpha():
    mesh = textured_box((1, 1, 1), (200, 30, 40), holes=True)
    grey = alpha_only(mesh, grey=0.5)
    image = grey.materials[0].image
    assert (image[..., :3] == 255).all() and (image[..., 3] == mesh.materials[0].image[..., 3]).all()
    rgba = grey.color_at(np.arange(4), np.full((4, 3), 1 / 3))
    assert np.allclose(rgba[:, :3], 0.5)
    coloured = TexturedMesh(
        mesh.vertices, mesh.faces, (Material("c", np.array([0.2, 0.9, 0.1, 1.0])),), mesh.face_material
    )
    assert np.allclose(alpha_only(coloured, 0.8).color_at(np.array([0]), np.array([[1.0, 0, 0]])), [[0.8] * 3 + [1]])


def test_a_shape_against_itself_scores_one():
    shape = [textured_box((1, 0.2, 1), (180, 120, 60)), textured_box((0.2, 1, 0.2), (60, 60, 200), center=(0, -0.6, 0))]
    row = compare_to_reference(shape, shape, SMALL)
    assert row["ssim_alpha"] == pytest.approx(1.0) and row["ssim_color"] == pytest.approx(1.0)
    assert len(row["view_ssim_alpha"]) == 3 and row["lpips"] is None


def test_alpha_ssim_ignores_colour_but_sees_holes():
    reference = [textured_box((1, 1, 1), (180, 120, 60))]
    recoloured = [textured_box((1, 1, 1), (40, 200, 90))]
    holed = [textured_box((1, 1, 1), (180, 120, 60), holes=True)]
    row = compare_to_reference(reference, recoloured, SMALL)
    assert row["ssim_alpha"] == pytest.approx(1.0) and row["ssim_color"] < 0.99
    assert compare_to_reference(reference, holed, SMALL)["ssim_alpha"] < 0.95


def test_the_reference_normalisation_penalises_a_scaled_result():
    reference = [textured_box((1, 1, 1), (180, 120, 60))]
    scaled = [textured_box((1.6, 1.6, 1.6), (180, 120, 60))]
    assert compare_to_reference(reference, scaled, SMALL)["ssim_alpha"] < 0.9


def _shape_folder(folder, mesh):
    folder.mkdir(parents=True)
    export_obj({"part": mesh}, folder, "shape")


def test_eval_meshes_scores_matching_names_skips_the_rest_and_resumes(tmp_path, capsys):
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    for name, rgb in (("a", (200, 40, 40)), ("b", (40, 200, 40)), ("c", (40, 40, 200))):
        _shape_folder(gt / name, textured_box((1, 0.5, 0.8), rgb))
    _shape_folder(pred / "a", textured_box((1, 0.5, 0.8), (200, 40, 40)))
    _shape_folder(pred / "b", textured_box((1, 0.5, 0.8), (200, 200, 40), holes=True))
    (pred / "c").mkdir()
    (pred / "c" / "shape.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 9\n")  # a face naming a missing vertex
    out = tmp_path / "report.json"
    args = ["eval", "meshes", str(pred), "--reference", str(gt), "--json", str(out), "--views", "3", "--size", "48"]
    assert main(args + ["--quiet"]) == 0
    report = json.loads(out.read_text())
    rows = {r["shape"]: r for r in report["per_shape"]}
    assert set(rows) == {"a", "b"} and rows["a"]["ssim_alpha"] == pytest.approx(1.0)
    assert rows["b"]["ssim_alpha"] < 0.95 and rows["b"]["ssim_color"] < rows["a"]["ssim_color"]
    assert [s["shape"] for s in report["skipped"]] == ["c"] and "shape.obj" in report["skipped"][0]["reason"]
    assert report["protocol"]["views"] == 3 and report["protocol"]["size"] == 48 and report["lpips"] is None
    assert "tmnet: skipped c:" in capsys.readouterr().err
    # a second run with the same protocol keeps the rows it has: b's prediction is gone, its row stays
    (pred / "b" / "shape.obj").unlink()
    assert main(args + ["--quiet"]) == 0
    again = json.loads(out.read_text())
    assert [r["shape"] for r in again["per_shape"]] == ["a", "b"] and again["ssim_alpha"] == report["ssim_alpha"]


def test_eval_meshes_with_nothing_to_score_exits_2(tmp_path, capsys):
    gt, pred = tmp_path / "gt", tmp_path / "pred"
    _shape_folder(gt / "a", textured_box((1, 1, 1), (200, 40, 40)))
    pred.mkdir()
    out = tmp_path / "r.json"
    assert main(["eval", "meshes", str(pred), "--reference", str(gt), "--json", str(out), "--quiet"]) == 2
    assert "no shape named 'a'" in capsys.readouterr().err
    missing = tmp_path / "lpips.npz"
    code = main(["eval", "meshes", str(pred), "--reference", str(gt), "--json", str(out), "--lpips", str(missing)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--lpips" in err[0] and str(missing) in err[0]
