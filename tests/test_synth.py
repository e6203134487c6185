import json

import numpy as np
import pytest

from tmnet_jax.data.procedural.synth import make_shape, synthesize
from tmnet_jax.data.shapes import load_textured_shape
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import validate_mesh
from tmnet_jax.geometry.structure import StructureLayout, structure_codes


def test_deterministic_per_seed_and_varied():
    a, b = make_shape("chair", 3, 7), make_shape("chair", 3, 7)
    assert list(a.parts) == list(b.parts) and a.style == b.style and a.params == b.params
    for name in a.parts:
        np.testing.assert_array_equal(a.parts[name].vertices, b.parts[name].vertices)
        np.testing.assert_array_equal(a.parts[name].materials[0].image, b.parts[name].materials[0].image)
    others = [make_shape("chair", 3, k) for k in range(8)]
    assert len({round(s.params["seat_width"], 6) for s in others}) == 8
    assert (
        len(
            {s.params["back_kind"] for s in others}
            | {s.params["back_kind"] for s in (make_shape("chair", 4, k) for k in range(8))}
        )
        == 3
    )


@pytest.mark.parametrize("category", ["chair", "table"])
def test_shapes_are_valid_furniture(category):
    cat = get_category(category)
    for index in range(6):
        shape = make_shape(category, 11, index)
        assert set(shape.parts) <= set(cat.parts) and cat.seed in shape.parts
        lowest = min(p.vertices[:, 1].min() for p in shape.parts.values())
        assert abs(lowest) < 1e-9  # standing on the floor
        for part in shape.parts.values():
            validate_mesh(part.vertices, part.faces, part.source)
            assert part.uv is not None and part.materials[0].image.shape == (256, 256, 4)
        meshes = {n: p.mesh for n, p in shape.parts.items()}
        codes = structure_codes(meshes, category)
        lay = StructureLayout(cat.num_parts)
        legs = [n for n in shape.parts if "leg" in n]
        top = "seat" if category == "chair" else "surface"
        for leg in legs:  # every leg holds up the seat / table top
            assert codes[cat.part_index(leg), lay.supports.start + cat.part_index(top)] == 1.0, (index, leg)
            assert codes[cat.part_index(leg), lay.symmetric] == 1.0
        if category == "chair":
            assert codes[cat.part_index("seat"), lay.supports.start + cat.part_index("back")] == 1.0


def test_legs_share_a_texture_and_styles_correlate():
    for index in range(10):
        shape = make_shape("chair", 5, index)
        legs = [shape.parts[f"leg_ver_{i}"].materials[0].image for i in range(1, 5)]
        assert all(np.array_equal(legs[0], x) for x in legs[1:])
        if shape.style == "wooden":
            assert set(shape.materials.values()) == {"wood_grain"}


def test_synthesize_writes_raw_folders_and_resumes(tmp_path):
    out = tmp_path / "raw"
    written = synthesize("table", 3, 1, out)
    assert [p.name for p in written] == ["table_00000", "table_00001", "table_00002"]
    meta = json.loads((out / "table_00001" / "shape.json").read_text())
    assert meta["seed"] == 1 and meta["category"] == "table" and "surface" in meta["parts"]
    parts = load_textured_shape(out / "table_00001")
    assert set(parts) == set(meta["parts"])
    assert all(p.materials[0].image is not None for p in parts.values())
    assert [p.name for p in out.glob(".*")] == [".tmnet.lock"]  # no temporary folders left, only the lock
    before = (out / "table_00000" / "surface.obj").stat().st_mtime_ns
    synthesize("table", 4, 1, out)  # resumes: existing shapes are kept, one is added
    assert (out / "table_00000" / "surface.obj").stat().st_mtime_ns == before
    assert (out / "table_00003" / "shape.json").exists()


def test_unknown_category_is_refused():
    with pytest.raises(TmnetError, match="bicycle"):
        make_shape("bicycle", 0, 0)
