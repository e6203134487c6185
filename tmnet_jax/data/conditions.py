"""Condition vectors of the PixelSNAIL priors, built the same way for training and sampling.

The seed part (the category's first part, DESIGN.md 4) is conditioned on its
geometry; every other part on its geometry and the seed part's texture, always
in the order [geometry, seed texture] (the authors swap the order between
training and sampling: DESIGN.md 8). `prior_condition` is the one place that
order is written; the training source and the generation pipeline both call it.

Geometry: until the PartVAE latents exist (RUN/part_vae), `geometry_descriptor`
stands in for z_p: per-channel mean and standard deviation of the part's
normalised ACAP features over its vertices plus the part's structure-code row.
"""

from __future__ import annotations

import numpy as np


def geometry_descriptor(features: np.ndarray, structure_row: np.ndarray) -> np.ndarray:
    """features (N, 9) normalised ACAP features of one part, structure_row (S,) -> (18 + S,) float32."""
    features = np.asarray(features, np.float32)
    return np.concatenate([features.mean(0), features.std(0), np.asarray(structure_row, np.float32)]).astype(np.float32)


def prior_condition(geometry: np.ndarray, seed_texture: np.ndarray | None = None) -> np.ndarray:
    """The condition vector of a part: geometry (G,) for the seed part, [geometry, seed texture
    features] (G + T,) for the others. Batched inputs (B, G), (B, T) give (B, G[+T])."""
    geometry = np.asarray(geometry, np.float32)
    if seed_texture is None:
        return geometry
    return np.concatenate([geometry, np.asarray(seed_texture, np.float32)], axis=-1)
