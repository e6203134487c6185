"""Condition vectors of the PixelSNAIL priors, built the same way for training and sampling.

The seed part (the category's first part, docs/representation.md#categories-and-parts) is conditioned on its
geometry; every other part on its geometry and the seed part's texture, in the order [geometry, seed texture]
for training and sampling alike (the authors swap the order between training, [texture, geometry], and sampling:
docs/reference.md#known-defects-of-the-authors-code; `prior_condition_order` "texture_first" is their training
order, for their weights). `prior_condition` is the one place that order is written; the training source and the
generation pipeline both call it.

The part's geometry vector (`part_geometry`) is one of
- "part_latent" (the paper's): its PartVAE latent z_p followed by a one-hot of
  the part index (a PartVAE shared by several parts, e.g. the four legs, gives
  latents that do not say which part they are; one prior serves all the other
  parts);
- "descriptor" (needs no PartVAE): per-channel mean and standard deviation of
  the part's normalised ACAP features plus its structure-code row;
- "latent" (the authors'): the PartVAE latent z_p alone (their priors are per part).
"""

from __future__ import annotations

import numpy as np

GEOMETRY_CONDITIONS = ("part_latent", "descriptor", "latent")
CONDITION_ORDERS = ("geometry_first", "texture_first")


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
    "latent" -> latent (d,); "descriptor" -> geometry_descriptor(features, structure_row). float32."""
    if kind in ("part_latent", "latent") and latent is None:
        raise ValueError(f"{kind} conditions need the part's PartVAE latent")
    if kind == "latent":
        return np.asarray(latent, np.float32)
    if kind == "part_latent":
        one_hot = np.zeros(num_parts, np.float32)
        one_hot[part] = 1.0
        return np.concatenate([np.asarray(latent, np.float32), one_hot])
    if kind == "descriptor":
        if features is None or structure_row is None:
            raise ValueError("descriptor conditions need the part's features and structure row")
        return geometry_descriptor(features, structure_row)
    raise ValueError(f"geometry condition must be one of {GEOMETRY_CONDITIONS}, got {kind!r}")


def prior_condition(
    geometry: np.ndarray, seed_texture: np.ndarray | None = None, order: str = "geometry_first"
) -> np.ndarray:
    """The condition vector of a part: geometry (G,) for the seed part, [geometry, seed texture
    features] (G + T,) for the others ([seed texture, geometry] with order "texture_first", the order the
    authors trained with). Batched inputs (B, G), (B, T) give (B, G[+T])."""
    if order not in CONDITION_ORDERS:
        raise ValueError(f"condition order must be one of {CONDITION_ORDERS}, got {order!r}")
    geometry = np.asarray(geometry, np.float32)
    if seed_texture is None:
        return geometry
    parts = [geometry, np.asarray(seed_texture, np.float32)]
    return np.concatenate(parts[::-1] if order == "texture_first" else parts, axis=-1)
