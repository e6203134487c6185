"""Image-guided texturing's measures of a render against its guide image, inside a foreground mask.

- `masked_ssim`: scikit-image's SSIM map (7 x 7 windows, per channel, averaged over the channels), averaged
  over the mask's pixels (1 = identical there);
- `dominant_lab`: the Lab colour of the most common RGB bin (its pixels' mean), for "which colour is it";
- `lab_histogram_emd`: the colour distributions of the two masked regions compared in CIELAB: per channel
  (L in [0, 100], a and b in [-128, 128]) the earth mover's distance between the two normalised histograms of
  `bins` bins (one-dimensional, so the closed form: the area between the cumulative histograms, in Lab units),
  summed over the three channels. Two uniform colours are their Lab L1 distance apart, to within a bin width.
"""

from __future__ import annotations

import numpy as np

from tmnet_jax.errors import ShapeError

LAB_RANGES = ((0.0, 100.0), (-128.0, 128.0), (-128.0, 128.0))


def _rgb_and_mask(image: np.ndarray, mask: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    image, mask = np.asarray(image), np.asarray(mask, bool)
    if image.ndim != 3 or image.shape[-1] != 3 or image.dtype != np.uint8 or mask.shape != image.shape[:2]:
        raise ShapeError(
            f"{what}: an (H, W, 3) uint8 image and an (H, W) mask expected, got {image.shape}, {mask.shape}"
        )
    if not mask.any():
        raise ShapeError(f"{what}: the mask is empty")
    return image, mask


def masked_ssim(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> float:
    """Mean SSIM over the pixels of mask (H, W) bool between uint8 images a, b (H, W, 3) (H, W >= 7)."""
    from skimage.metrics import structural_similarity

    a, mask = _rgb_and_mask(a, mask, "masked_ssim")
    b, _ = _rgb_and_mask(b, mask, "masked_ssim")
    _, full = structural_similarity(a, b, channel_axis=-1, data_range=255, full=True)
    return float(full.mean(-1)[mask].mean())


def lab_histograms(image: np.ndarray, mask: np.ndarray, bins: int = 64) -> np.ndarray:
    """(3, bins) normalised histograms of L, a, b over the mask's pixels of an (H, W, 3) uint8 sRGB image."""
    from skimage.color import rgb2lab

    image, mask = _rgb_and_mask(image, mask, "lab_histograms")
    lab = rgb2lab(image[mask][None].astype(np.float64) / 255.0)[0]  # (M, 3)
    out = np.stack([np.histogram(lab[:, c], bins=bins, range=LAB_RANGES[c])[0] for c in range(3)]).astype(np.float64)
    return out / out.sum(1, keepdims=True)


def lab_histogram_emd(a: np.ndarray, mask_a: np.ndarray, b: np.ndarray, mask_b: np.ndarray, bins: int = 64) -> float:
    """Earth mover's distance (Lab units, summed over L, a, b) between the Lab histograms of a's pixels in
    mask_a and b's in mask_b (uint8 (H, W, 3) images, (H, W) masks; the two may differ in size)."""
    ha, hb = lab_histograms(a, mask_a, bins), lab_histograms(b, mask_b, bins)
    widths = np.asarray([(hi - lo) / bins for lo, hi in LAB_RANGES])
    return float((np.abs(np.cumsum(ha - hb, axis=1)).sum(1) * widths).sum())


def dominant_lab(image: np.ndarray, mask: np.ndarray, levels: int = 8) -> np.ndarray:
    """(3,) CIELAB of the dominant colour of an (H, W, 3) uint8 sRGB image inside mask (H, W): the pixels are
    binned on a levels^3 RGB grid and the mean Lab of the most populated bin's pixels returned."""
    from skimage.color import rgb2lab

    image, mask = _rgb_and_mask(image, mask, "dominant_lab")
    pixels = image[mask].astype(np.int64)  # (M, 3)
    bins = (pixels * levels // 256) @ np.array([levels * levels, levels, 1])
    top = np.bincount(bins).argmax()
    return rgb2lab(pixels[bins == top][None].astype(np.float64) / 255.0)[0].mean(0)
