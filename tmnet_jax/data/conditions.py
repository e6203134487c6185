"""Condition vectors of the PixelSNAIL priors, built the same way for training and sampling.

The seed part (the category's first part, docs/representation.md#categories-and-parts) is conditioned on its
geometry; every other part on its geometry and the seed part's texture, always
in the order [geometry, seed texture] (the authors swap the order between
training and sampling: docs/models.md#known-defects-of-the-authors-code). `prior_condition` is the one place that
order is written; the training source and the generation pipeline both call it.

The part's geometry vector (`part_geometry`) is one of
- "part_latent" (the paper's): its PartVAE latent z_p followed by a one-hot of
  the part index (a PartVAE shared by several parts, e.g. the four legs, gives
  latents that do not say which part they are; one prior serves all the other
  parts);
- "descriptor" (needs no PartVAE): per-channel mean and standard deviation of
  the part's normalised ACAP features plus its structure-code row.
"""

from __future__ import annotations

import numpy as np

GEOMETRY_CONDITIONS = ("part_latent", "descriptor")


def geometry_descriptor(features: np.ndarray, structure_row: np.ndarray) -> np.ndarray:
    """features (N, 9) normalised ACAP features of one part, structure_row (S,) -> (18 + S,) float32."""
    features = np.asarray(features, np.float32)
    return np.concatenate([features.mean(0), features.std(0), np.asarray(structure_row, np.float32)]).astype(np.float32)


def part_geometry(
    kind: str,
    part: int,
    num_parts: int,
    *,
    latent: np.ndarray | None = None,
    features: np.ndarray | None = None,
    structure_row: np.ndarray | None = None,
) -> np.ndarray:
    """The geometry vector of part `part` of a shape: "part_latent" -> [latent (d,), one-hot (num_parts,)];
    "descriptor" -> geometry_descriptor(features, structure_row). float32."""
    if kind == "part_latent":
        if latent is None:
            raise ValueError("part_latent conditions need the part's PartVAE latent")
        one_hot = np.zeros(num_parts, np.float32)
        one_hot[part] = 1.0
        return np.concatenate([np.asarray(latent, np.float32), one_hot])
    if kind == "descriptor":
        if features is None or structure_row is None:
            raise ValueError("descriptor conditions need the part's features and structure row")
        return geometry_descriptor(features, structure_row)
    raise ValueError(f"geometry condition must be one of {GEOMETRY_CONDITIONS}, got {kind!r}")


def prior_condition(geometry: np.ndarray, seed_texture: np.ndarray | None = None) -> np.ndarray:
    """The condition vector of a part: geometry (G,) for the seed part, [geometry, seed texture
    features] (G + T,) for the others. Batched inputs (B, G), (B, T) give (B, G[+T])."""
    geometry = np.asarray(geometry, np.float32)
    if seed_texture is None:
        return geometry
    return np.concatenate([geometry, np.asarray(seed_texture, np.float32)], axis=-1)
