"""Mirrored and rescaled copies of the training shapes (data/augment.py, `prepare --mirror --scale`)."""

import json
from dataclasses import replace

import numpy as np
import pytest
from cli_run import run_cli

from tmnet_jax.data.augment import AugmentConfig, augmented_parts, base_name, variant_of
from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.prepare import PrepareConfig, prepare, settings, split_of
from tmnet_jax.data.procedural.synth import synthesize
from tmnet_jax.data.raw import load_raw_textured
from tmnet_jax.data.references import reference_parts
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.categories import mirror_part
from tmnet_jax.geometry.registration import RegistrationConfig

FAST = PrepareConfig("table", test_fraction=0.3, registration=RegistrationConfig(iterations=2), bake=BakeConfig(l=8))


def test_mirrored_parts_swap_sides():
    assert mirror_part("chair", "hand_1") == "hand_2" and mirror_part("chair", "leg_ver_4") == "leg_ver_3"
    assert mirror_part("chair", "back") == "back" and mirror_part("table", "left_leg3") == "right_leg3"
    assert (
        mirror_part("car", "right_front_wheel") == "left_front_wheel" and mirror_part("plane", "up_tail") == "up_tail"
    )


def test_a_mirrored_copy_is_the_shape_reflected_with_its_sides_renamed(tmp_path):
    synthesize("chair", 1, 3, tmp_path / "raw")
    folder = next(p for p in sorted((tmp_path / "raw").iterdir()) if p.is_dir())
    parts = load_raw_textured(folder, "chair")
    mirrored = augmented_parts(parts, "mirror", "chair")
    assert set(mirrored) == {mirror_part("chair", p) for p in parts}
    for part, mesh in parts.items():
        copy = mirrored[mirror_part("chair", part)]
        np.testing.assert_allclose(copy.vertices, mesh.vertices * [-1, 1, 1])
        np.testing.assert_array_equal(copy.faces, mesh.faces[:, ::-1])  # the winding stays outward
        np.testing.assert_array_equal(copy.uv, mesh.uv)  # the texture goes with the surface
    scaled = augmented_parts(parts, "scale0.9x1x1.1", "chair")
    np.testing.assert_allclose(scaled["seat"].vertices, parts["seat"].vertices * [0.9, 1.0, 1.1])
    np.testing.assert_array_equal(scaled["seat"].faces, parts["seat"].faces)
    with pytest.raises(TmnetError, match="unknown augmentation"):
        augmented_parts(parts, "twist", "chair")
    with pytest.raises(TmnetError, match="three factors"):
        AugmentConfig(scales=((3.0, 1.0, 1.0),))


def test_prepare_adds_copies_of_the_training_shapes_only(tmp_path):
    synthesize("table", 6, 5, tmp_path / "raw")
    config = replace(FAST, augment=AugmentConfig(mirror=True, scales=((0.9, 1.0, 1.1),)))
    result = prepare(tmp_path / "raw", tmp_path / "data", config)
    assert result["failed"] == []
    dataset = Dataset.open(tmp_path / "data")
    train, test = dataset.split("train"), dataset.split("test")
    raw_train = [n for n in train if variant_of(n) is None]
    assert test and all(variant_of(n) is None for n in test)  # nothing of a test shape is in training
    assert sorted(n for n in train if variant_of(n)) == sorted(
        f"{n}~{v}" for n in raw_train for v in ("mirror", "scale0.9x1x1.1")
    )
    assert all(split_of(base_name(n), 0.3, 0) == "train" for n in train)
    # a copy's reference meshes are rebuilt from its raw shape
    reference, _ = reference_parts(dataset)
    name = raw_train[0]
    original, mirrored = reference(name), reference(f"{name}~mirror")
    lo = lambda parts: np.concatenate([m.vertices for m in parts.values()]).min(0)  # noqa: E731
    np.testing.assert_allclose(lo(mirrored)[[1, 2]], lo(original)[[1, 2]], atol=1e-9)
    # registered boxes of the mirrored copy are the original's mirrored (up to the registration's tolerance)
    a = dataset.geometry(name)["vertices"][dataset.geometry(name)["exists"].astype(bool)]
    b = dataset.geometry(f"{name}~mirror")["vertices"][dataset.geometry(name)["exists"].astype(bool)]
    assert abs(a[..., 0].mean() + b[..., 0].mean()) < 0.02 and abs(a[..., 1].mean() - b[..., 1].mean()) < 0.02
    manifest = json.loads((tmp_path / "data" / "manifest.json").read_text())
    assert manifest["config"]["augment"] == {"mirror": True, "scales": [[0.9, 1.0, 1.1]]}
    again = prepare(tmp_path / "raw", tmp_path / "data", config)  # resumes: nothing to do
    assert again["new"] == 0 and again["skipped"] == len(train) + len(test)


def test_no_augmentation_records_the_settings_as_before():
    assert "augment" not in settings(FAST)


def test_a_bad_scale_is_a_usage_error(tmp_path):
    rc, err = run_cli("data", "prepare", tmp_path, "--category", "table", "--out", tmp_path / "d", "--scale", "3,1,1")
    assert rc == 2 and any("three factors" in line for line in err)
