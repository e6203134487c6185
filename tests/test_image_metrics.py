"""The image-guided measures against their closed forms, and reading a guide image of any common format."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.color import rgb2lab

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.image_metrics import lab_histogram_emd, masked_ssim
from tmnet_jax.geometry.png import ImageFileError, read_image_rgba


def _uniform(colour, size=(24, 24)):
    return np.broadcast_to(np.asarray(colour, np.uint8), (*size, 3)).copy()


def test_masked_ssim_is_one_for_identical_images_and_counts_only_the_mask():
    rng = np.random.default_rng(0)
    a = rng.integers(0, 256, (32, 32, 3), dtype=np.uint8)
    mask = np.zeros((32, 32), bool)
    mask[:, :16] = True
    b = a.copy()
    b[:, 24:] = 255 - b[:, 24:]  # changed only well outside the mask (beyond the 7 x 7 windows' reach)
    assert masked_ssim(a, a, mask) == pytest.approx(1.0)
    assert masked_ssim(a, b, mask) == pytest.approx(1.0)
    assert masked_ssim(a, b, ~mask) < 0.9
    with pytest.raises(ShapeError, match="empty"):
        masked_ssim(a, b, np.zeros_like(mask))


def test_lab_emd_of_two_uniform_colours_is_their_lab_distance():
    red, blue = (200, 30, 40), (20, 60, 210)
    mask = np.ones((24, 24), bool)
    expected = np.abs(rgb2lab(np.asarray([[red]]) / 255.0) - rgb2lab(np.asarray([[blue]]) / 255.0)).sum()
    emd = lab_histogram_emd(_uniform(red), mask, _uniform(blue), mask, bins=256)
    # each channel's mass moves between two bins: exact to within a bin width (L: 100 / 256, a and b: 1)
    assert emd == pytest.approx(expected, abs=100 / 256 + 2.0)
    assert lab_histogram_emd(_uniform(red), mask, _uniform(red), mask) == 0.0
    # half the pixels of another colour: half the mass moves, half the distance
    half = _uniform(red)
    half[:12] = blue
    assert lab_histogram_emd(half, mask, _uniform(red), mask, bins=256) == pytest.approx(emd / 2, rel=1e-6)
    # only the masked pixels count, and the two masks may differ
    small = np.zeros((24, 24), bool)
    small[12:] = True
    assert lab_histogram_emd(half, small, _uniform(red), mask) == 0.0


def test_read_image_of_png_and_jpeg_and_refusals(tmp_path):
    from PIL import Image

    rgb = np.random.default_rng(1).integers(0, 256, (20, 30, 3), dtype=np.uint8)
    Image.fromarray(rgb).save(tmp_path / "a.png")
    out = read_image_rgba(tmp_path / "a.png")
    assert out.shape == (20, 30, 4) and (out[..., 3] == 255).all() and (out[..., :3] == rgb).all()
    Image.fromarray(rgb).save(tmp_path / "a.jpg", quality=95)
    assert read_image_rgba(tmp_path / "a.jpg").shape == (20, 30, 4)
    (tmp_path / "b.png").write_text("not an image")
    with pytest.raises(ImageFileError, match="b.png: not a readable image"):
        read_image_rgba(tmp_path / "b.png")
    with pytest.raises(ImageFileError, match="c.png: no such image file"):
        read_image_rgba(tmp_path / "c.png")
    with pytest.raises(ImageFileError, match="over the 100 pixel decode limit"):
        read_image_rgba(tmp_path / "a.png", max_pixels=100)
