"""A run written by an earlier version (tests/data/run_0_1, see its README) still loads and generates the same
shapes: its config.json files, checkpoints (model items only), groups, normaliser and encoded index. (The legs'
atlases are the current version's: maps drawn in a batch of several changed with the per-row keys.)"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tmnet_jax.geometry.png import read_png_rgba
from tmnet_jax.inference import load_run
from tmnet_jax.pipeline.results import write_textured

# every test here trains a run or loads one and generates from it
pytestmark = pytest.mark.slow

DATA = Path(__file__).resolve().parent / "data" / "run_0_1"


def _obj_vertices(path: Path) -> np.ndarray:
    lines = path.read_text().splitlines()
    return np.array([[float(x) for x in line.split()[1:4]] for line in lines if line.startswith("v ")], np.float32)


@pytest.fixture(scope="module")
def old_run():
    return load_run(DATA / "run")


def test_an_old_run_generates_the_shapes_it_generated(old_run, tmp_path):
    expected = np.load(DATA / "expected" / "vertices.npz")
    for k in range(2):
        shape = old_run.generate_one(k, seed=0)
        write_textured(tmp_path / shape.name, shape, views=1, size=32)
        then = DATA / "expected" / shape.name
        np.testing.assert_allclose(_obj_vertices(tmp_path / shape.name / "shape.obj"), expected[shape.name], atol=1e-5)
        record, old_record = (json.loads((p / "structure.json").read_text()) for p in (tmp_path / shape.name, then))
        assert (
            record["parts"].keys() == old_record["parts"].keys()
            and record["texture_from"] == old_record["texture_from"]
        )
        for part, fields in old_record["parts"].items():
            np.testing.assert_allclose(record["parts"][part]["center"], fields["center"], atol=1e-6)
        atlases = sorted(p.name for p in then.glob("shape_*.png"))
        assert atlases == sorted(p.name for p in (tmp_path / shape.name).glob("shape_*.png"))
        for name in atlases:
            same = read_png_rgba(tmp_path / shape.name / name) == read_png_rgba(then / name)
            assert same.mean() > 0.99, (shape.name, name, same.mean())


def test_an_old_run_generates_the_same_geometry(old_run):
    (sample,) = old_run.generate_geometry(1, seed=0)
    vertices, _ = sample.shape.merged()
    expected = np.load(DATA / "expected" / "vertices.npz")["geometry_shape_0_0000"]
    np.testing.assert_allclose(vertices.astype(np.float32), expected, atol=1e-5)
