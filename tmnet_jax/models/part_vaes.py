"""The PartVAEs of a run as one object: a model per part group, which group models each part,
and the feature normaliser (what geometry encoding and decoding need; restored by
`tmnet_jax.runs.restore.load_part_vaes`)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from tmnet_jax.geometry.acap import FeatureNormalizer, reconstruct_vertices
from tmnet_jax.geometry.box import template_box
from tmnet_jax.models.part_vae import PartVAE
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.program_cache import kept


@dataclass
class PartVAEs:
    """category: the run's category; models: group -> PartVAE; part_group: part index -> group
    (parts whose group had no training data are absent); normalizer: the data set's feature ranges."""

    category: str
    models: dict[str, PartVAE]
    part_group: dict[int, str]
    normalizer: FeatureNormalizer

    @property
    def latent(self) -> int:
        """The latent size d of every group's PartVAE."""
        return next(iter(self.models.values())).config.latent

    def encode(self, part_features: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Normalised features (n, N, 9) of one shape -> posterior means (n, d) (zeros for absent parts
        or parts whose group had no training data)."""
        out = np.zeros((len(exists), self.latent), np.float32)
        for part in np.flatnonzero(exists):
            group = self.part_group.get(int(part))
            if group is not None:
                out[part] = np.asarray(
                    _encode(*split_model(self.models[group]), jnp.asarray(part_features[part][None]))
                )[0]
        return out

    def decode(self, latents: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Latents (n, d) -> normalised features (n, N, 9) (zeros for absent or unmodelled parts)."""
        n_vertices = next(iter(self.models.values())).num_vertices
        out = np.zeros((len(exists), n_vertices, 9), np.float32)
        for part in np.flatnonzero(exists):
            group = self.part_group.get(int(part))
            if group is not None:
                out[part] = np.asarray(
                    _decode(*split_model(self.models[group]), np.asarray(latents[part][None], np.float32))
                )[0]
        return out

    def vertices(self, features: np.ndarray, centers: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Normalised features (n, N, 9) -> vertices (n, N, 3) with each present part's vertex mean at its center."""
        box = template_box(self.category)
        out = np.zeros(features.shape[:2] + (3,))
        for part in np.flatnonzero(exists):
            out[part] = reconstruct_vertices(self.normalizer.denormalize(features[part]), center=centers[part], box=box)
        return out


@partial(jax.jit, static_argnums=0)
def _encode(graphdef, params, extra, features):
    return model_of(graphdef, params, extra).encode(features)[0]


@kept
def _decode(graphdef, params, extra, z):
    return model_of(graphdef, params, extra).decode(z)
