"""Hole counting on atlas patches (`tmnet_jax.geometry.holes`), the dominant colour of an image, and the holes
reports of `tmnet eval` and the result records."""

from __future__ import annotations

import numpy as np
import pytest

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.box import PATCH_NAMES
from tmnet_jax.geometry.holes import (
    count_distribution,
    hole_count,
    patch_alpha,
    total_variation,
    total_variation_floor,
    transparent_components,
)
from tmnet_jax.geometry.image_metrics import dominant_lab


def slatted_alpha(l: int = 64, gaps: int = 3, gap_width: int = 4) -> np.ndarray:
    """An opaque patch with `gaps` vertical transparent gaps (slats between them), closed at top and bottom."""
    alpha = np.ones((l, l))
    xs = np.linspace(8, l - 8, gaps + 2)[1:-1].astype(int)
    for x in xs:
        alpha[6 : l - 6, x : x + gap_width] = 0.0
    return alpha


def test_slat_gaps_are_counted_one_each():
    for gaps in (1, 3, 5):
        assert transparent_components(slatted_alpha(gaps=gaps)) == gaps
    assert transparent_components(np.ones((64, 64))) == 0
    assert transparent_components(np.zeros((64, 64))) == 1  # one transparent region: the whole patch


def test_specks_below_the_area_threshold_are_ignored():
    alpha = slatted_alpha(gaps=2)
    alpha[2, 2] = alpha[60, 60] = 0.0  # one-texel specks (1 / 4096 of the patch, under 0.2 %)
    alpha[1:4, 40:43] = 0.2  # 9 texels: above 0.2 % (8.2 texels) and below one half: a hole
    assert transparent_components(alpha) == 3
    assert transparent_components(alpha, min_fraction=0.0) == 5


def test_components_are_four_connected_and_use_the_threshold():
    alpha = np.ones((64, 64))
    alpha[10:20, 10:20] = 0.49
    alpha[20:30, 20:30] = 0.0  # touches the first block at a corner only: a second component
    assert transparent_components(alpha) == 2
    alpha[10:20, 10:20] = 0.5  # at the threshold: opaque
    assert transparent_components(alpha) == 1


def test_hole_count_reads_the_front_patch_of_uint8_and_unit_patches():
    patches = np.full((6, 64, 64, 4), 255, np.uint8)
    patches[PATCH_NAMES.index("front"), ..., 3] = (slatted_alpha(gaps=4) * 255).astype(np.uint8)
    patches[PATCH_NAMES.index("back"), ..., 3] = 0  # other patches do not count
    assert hole_count(patches) == 4
    unit = patches.astype(np.float32) / 127.5 - 1.0  # decoder outputs in [-1, 1]
    assert hole_count(unit) == 4
    assert np.allclose(patch_alpha(unit), patch_alpha(patches), atol=1e-6)
    assert hole_count(patches[..., :3]) == 0  # RGB patches have no holes
    with pytest.raises(ShapeError):
        hole_count(np.zeros((5, 64, 64, 4)))


def test_count_distribution_and_total_variation_closed_form():
    d = count_distribution([0, 0, 3, 3, 3, 5])
    assert d == {"shapes": 6, "holey_fraction": 4 / 6, "counts": {"0": 2 / 6, "3": 3 / 6, "5": 1 / 6}}
    assert count_distribution([]) == {"shapes": 0, "holey_fraction": 0.0, "counts": {}}
    p, q = {"0": 0.5, "1": 0.5}, {"1": 0.25, "2": 0.75}
    assert total_variation(p, q) == pytest.approx(0.5 * (0.5 + 0.25 + 0.75))
    assert total_variation(p, p) == 0.0
    assert total_variation({"0": 1.0}, {"1": 1.0}) == 1.0


def test_total_variation_floor_is_the_sampling_noise_of_n_draws():
    # one draw from two equal outcomes is always half off; many draws approach the distribution itself
    assert total_variation_floor([0, 1], 1, draws=50) == {"median": 0.5, "p90": 0.5, "n": 1, "draws": 50}
    # n = 2 from {0, 1}: both the same (probability 1/2, TVD 0.5) or one each (TVD 0)
    two = total_variation_floor([0, 1], 2, draws=2000)
    assert two["p90"] == 0.5 and two["median"] in (0.0, 0.25, 0.5)
    floors = [total_variation_floor([0, 0, 1, 2, 3, 3], n, seed=1)["median"] for n in (4, 32, 512)]
    assert floors[0] > floors[1] > floors[2] > 0.0
    assert total_variation_floor([0, 3], 8, seed=3) == total_variation_floor([0, 3], 8, seed=3)
    assert total_variation_floor([], 8)["median"] == 0.0


def test_dominant_lab_is_the_majority_colour():
    from skimage.color import rgb2lab

    image = np.zeros((40, 40, 3), np.uint8)
    image[:] = (200, 30, 30)  # red
    image[:10] = (20, 20, 220)  # a quarter blue
    image[30:, :5] = (250, 250, 0)
    mask = np.ones((40, 40), bool)
    red = rgb2lab(np.array([[[200, 30, 30]]], np.float64) / 255.0)[0, 0]
    assert np.allclose(dominant_lab(image, mask), red, atol=1e-6)
    mask[10:] = False  # only the blue rows
    blue = rgb2lab(np.array([[[20, 20, 220]]], np.float64) / 255.0)[0, 0]
    assert np.allclose(dominant_lab(image, mask), blue, atol=1e-6)
    with pytest.raises(ShapeError):
        dominant_lab(image, np.zeros((40, 40), bool))


def fake_dataset(tmp_path, backs: dict[str, int | None], l: int = 64, test: tuple[str, ...] = ()):
    """A data set of chairs with only a back atlas: name -> its front patch's slat gaps (None: no back)."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_npz
    from tmnet_jax.geometry.box import patches_to_atlas
    from tmnet_jax.geometry.png import encode_png

    for name, gaps in backs.items():
        folder = tmp_path / "shapes" / name
        folder.mkdir(parents=True)
        atomic_write_npz(folder / "geometry.npz", exists=np.array([gaps is not None, 0], np.uint8))
        if gaps is not None:
            patches = np.full((6, l, l, 4), 255, np.uint8)
            if gaps:
                patches[PATCH_NAMES.index("front"), ..., 3] = (slatted_alpha(l, gaps) * 255).astype(np.uint8)
            (folder / "atlas_back.png").write_bytes(encode_png(patches_to_atlas(patches)))
    train = [n for n in backs if n not in test]
    return Dataset(tmp_path, {"parts": ["back", "seat"], "channels": 4, "splits": {"train": train, "test": list(test)}})


def test_most_holes_picks_the_shape_with_most_transparent_texels(tmp_path):
    from tmnet_jax.eval.holes import most_holes

    dataset = fake_dataset(tmp_path, {"solid": 0, "slatted": 5, "cut_out": 1, "no_back": None})
    assert most_holes(dataset, ["solid", "cut_out", "slatted"], 0) == "slatted"
    assert most_holes(dataset, ["no_back", "solid"], 0) == "solid"
    assert most_holes(dataset, ["solid", "cut_out"], 1) == "solid"  # no seat atlas anywhere: the first


def test_generated_holes_against_training_and_kept_holes(tmp_path):
    import jax

    from tmnet_jax.eval.holes import generated_holes, textured_holes

    backs = {"a": 0, "b": 3, "c": 3, "d": 1, "held_solid": 0, "held_slats": 4, "held_cut": 1}
    dataset = fake_dataset(tmp_path, backs, test=("held_solid", "held_slats", "held_cut"))

    def unit(gaps: int) -> np.ndarray:
        patches = np.ones((6, 64, 64, 4), np.float32)
        patches[PATCH_NAMES.index("front"), ..., 3] = slatted_alpha(64, gaps) * 2.0 - 1.0 if gaps else 1.0
        return patches

    report = generated_holes([{0: unit(3)}, {0: unit(0)}, {0: unit(3)}, {1: unit(2)}], dataset, 0)
    assert report["part"] == "back" and report["patch"] == "front"
    assert report["generated"] == {"shapes": 3, "holey_fraction": 2 / 3, "counts": {"0": 1 / 3, "3": 2 / 3}}
    assert report["training"]["counts"] == {"0": 0.25, "1": 0.25, "3": 0.5}
    assert report["total_variation"] == pytest.approx(0.5 * (abs(1 / 3 - 0.25) + 0.25 + abs(2 / 3 - 0.5)))

    seen = []

    def sample_seed(name, keys):  # keeps the holes of held_slats in 3 of 4 draws, never those of held_cut
        seen.append((name, len(keys)))
        assert all(isinstance(k, jax.Array) for k in keys)
        return np.stack([unit(4 if name == "held_slats" and j < 3 else 0) for j in range(len(keys))])

    kept = textured_holes(sample_seed, dataset, dataset.split("test"), 0, k=4, progress=False)
    assert seen == [("held_slats", 4), ("held_cut", 4)]  # solid held-out backs are not textured
    assert kept["shapes"] == 2 and kept["keep_fraction"] == 3 / 8
    assert kept["most_holes"] == {"shape": "held_slats", "data_holes": 4, "kept": 3, "of": 4}
