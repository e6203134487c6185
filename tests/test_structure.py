import numpy as np
import pytest

from tmnet_jax.data.procedural.builtin import round_table, simple_chair, slatted_armchair
from tmnet_jax.errors import UnknownPartError
from tmnet_jax.geometry.categories import CATEGORIES, get_category
from tmnet_jax.geometry.structure import StructureLayout, structure_codes


@pytest.mark.parametrize("category, size", [("chair", 25), ("table", 27), ("car", 23), ("plane", 37)])
def test_code_sizes(category, size):
    assert get_category(category).structure_size == size == StructureLayout(len(CATEGORIES[category].parts)).size


def _named(codes, category):
    cat = get_category(category)
    lay = StructureLayout(cat.num_parts)
    out = {}
    for i, part in enumerate(cat.parts):
        c = codes[i]
        out[part] = {
            "exists": c[lay.exists],
            "supports": {cat.parts[j] for j in np.flatnonzero(c[lay.supports])},
            "supported_by": {cat.parts[j] for j in np.flatnonzero(c[lay.supported_by])},
            "center": c[lay.center],
            "symmetric": c[lay.symmetric],
            "plane": c[lay.plane],
        }
    return out


def test_armchair_structure():
    _, parts = slatted_armchair()
    named = _named(structure_codes(parts, "chair"), "chair")
    legs = {"leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4"}
    assert named["seat"]["supported_by"] == legs
    assert named["seat"]["supports"] == {"back", "hand_1", "hand_2"}
    for leg in legs:
        assert named[leg]["supports"] == {"seat"}
        assert named[leg]["symmetric"] == 1.0
        np.testing.assert_allclose(named[leg]["plane"], [1, 0, 0, 0], atol=1e-3)  # the left-right plane x = 0
    assert named["hand_1"]["symmetric"] == named["hand_2"]["symmetric"] == 1.0
    # back and seat are symmetric in themselves but have no partner
    assert named["back"]["symmetric"] == 0.0 and named["seat"]["symmetric"] == 0.0
    for part, mesh in parts.items():
        np.testing.assert_allclose(named[part]["center"], mesh.vertices.mean(0))
        assert named[part]["exists"] == 1.0
    # supports / supported-by are transposes of each other
    codes = structure_codes(parts, "chair")
    lay = StructureLayout(8)
    np.testing.assert_array_equal(codes[:, lay.supports], codes[:, lay.supported_by].T)


def test_absent_parts_are_zero_and_table_parts():
    _, parts = simple_chair()
    codes = structure_codes(parts, "chair")
    cat = get_category("chair")
    for absent in ("hand_1", "hand_2"):
        assert not codes[cat.part_index(absent)].any()
    _, table = round_table()
    named = _named(structure_codes(table, "table"), "table")
    assert named["surface"]["supported_by"] == {"left_leg1", "left_leg2", "right_leg1", "right_leg2"}
    assert named["left_leg3"]["exists"] == 0.0


def test_off_center_shape_uses_its_own_symmetry_plane():
    _, parts = simple_chair()
    moved = {k: type(m)(m.vertices + [2.0, 0.0, -1.0], m.faces, k) for k, m in parts.items()}
    named = _named(structure_codes(moved, "chair"), "chair")
    np.testing.assert_allclose(named["leg_ver_1"]["plane"], [1, 0, 0, -2.0], atol=1e-3)


def test_unknown_part_is_an_error():
    _, parts = simple_chair()
    parts["wheel"] = parts["seat"]
    with pytest.raises(UnknownPartError, match="'wheel'"):
        structure_codes(parts, "chair")
