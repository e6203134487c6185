"""The part crops of a guide image as the image encoders see them."""

from __future__ import annotations

import numpy as np

VGG16_FEATURES = 1000  # the width of the VGG16 guide features: its ImageNet logits


def crops_to_rgb(crops: np.ndarray) -> np.ndarray:
    """Crops (..., S, S, 4) -> premultiplied RGB (..., S, S, 3) in [0, 1] (what VGG16 sees: black outside the
    mask)."""
    crops = np.asarray(crops, np.float32)
    mask = crops[..., 3:]
    return np.clip((crops[..., :3] / np.maximum(mask, 1e-6) + 1.0) * 0.5, 0.0, 1.0) * mask
