"""The TM-NET layout: export a prepared data set in the authors' layout (own vertex order), import it back."""

import numpy as np
import pytest
import scipy.io

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.importers.tmnet_layout import LayoutError, export_tmnet, import_tmnet, read_features, vertex_map
from tmnet_jax.geometry.box import template_box


@pytest.fixture(scope="module")
def their_order():
    """A vertex order of the authors' kind: a fixed permutation of ours."""
    return np.random.default_rng(5).permutation(2168)


def test_vertex_map_matches_by_position(their_order):
    box = template_box("chair")
    their_vertices = box.vertices[their_order] * [2.0, 3.0, 0.5] + 7.0  # their own scale and offset
    mapping = vertex_map(their_vertices, box)
    np.testing.assert_array_equal(mapping, their_order)
    with pytest.raises(LayoutError, match="2168 vertices"):
        vertex_map(their_vertices[:-1], box)
    broken = their_vertices.copy()
    broken[0] = broken[1]
    with pytest.raises(LayoutError, match="one-to-one"):
        vertex_map(broken, box)


@pytest.mark.parametrize("patches", [False, True])
def test_round_trip_through_the_authors_layout(prepared_tables, their_order, tmp_path, patches):
    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order, patches=patches)
    box = template_box("table", l=32)
    result = import_tmnet(src, "table", box.vertices[their_order], tmp_path / "imported", l=32)
    assert result["done"] == len(prepared_tables.shapes) and not result["failed"]
    back = Dataset.open(tmp_path / "imported")
    for shape in prepared_tables.shapes:
        a, b = prepared_tables.geometry(shape), back.geometry(shape)
        np.testing.assert_array_equal(a["exists"], b["exists"])
        np.testing.assert_allclose(b["features"], a["features"], atol=1e-6)
        np.testing.assert_allclose(b["structure"], a["structure"], atol=1e-6)
        for i in np.flatnonzero(a["exists"]):
            diag = np.linalg.norm(np.ptp(a["vertices"][i], 0))
            assert np.linalg.norm(b["vertices"][i] - a["vertices"][i], axis=1).mean() < 3e-3 * diag
            np.testing.assert_array_equal(back.atlas(shape, back.parts[i]), prepared_tables.atlas(shape, back.parts[i]))


def test_wrong_shapes_are_reported(prepared_tables, their_order, tmp_path):
    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order)
    victim = prepared_tables.shapes[0]
    mat = src / victim / f"{victim}_surface.mat"
    data = scipy.io.loadmat(mat)
    scipy.io.savemat(mat, {"fmlogdr": data["fmlogdr"][:, :2], "fms": data["fms"]})
    with pytest.raises(LayoutError, match=r"fmlogdr has shape \(2168, 2\), expected \(2168, 3\)"):
        read_features(mat, 2168)
    (src / "not_a_shape").mkdir()
    result = import_tmnet(src, "table", template_box("table", l=32).vertices[their_order], tmp_path / "imported", l=32)
    reasons = {f["name"]: f["reason"] for f in result["failed"]}
    assert set(reasons) == {victim, "not_a_shape"}
    assert "surface.mat" in reasons[victim] and "(2168, 3)" in reasons[victim]
    assert result["done"] == len(prepared_tables.shapes) - 1


@pytest.mark.slow
def test_cli_import_with_a_template_obj(prepared_tables, their_order, tmp_path):
    import subprocess
    import sys

    src = tmp_path / "tmnet"
    export_tmnet(prepared_tables, src, their_order)
    box = template_box("table", l=32)
    template = tmp_path / "box_table.obj"
    template.write_text("".join(f"v {x} {y} {z}\n" for x, y, z in box.vertices[their_order]))
    cmd = [
        sys.executable,
        "-m",
        "tmnet_jax.cli",
        "data",
        "import-tmnet",
        str(src),
        "--category",
        "table",
        "--template",
        str(template),
        "--out",
        str(tmp_path / "ds"),
        "--l",
        "32",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert Dataset.open(tmp_path / "ds").shapes == prepared_tables.shapes
