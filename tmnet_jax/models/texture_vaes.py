"""The TextureVAEs of a run as one object: one model shared by every part, or one per part (the
paper's Algorithm 1), and which model encodes and decodes each part (restored by
`tmnet_jax.runs.restore.load_texture_vaes`).

With one model per part, each part's index maps are in its own codebook. A part that had no
training data has no model of its own and is served by the seed part's (`fallback`).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import cast

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.models.conv import conv_jit
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.models.texture_features import seed_features
from tmnet_jax.models.texture_vae import TextureVAE, TextureVAEConfig, reconstruct

SHARED = "shared"


@dataclass
class TextureVAEs:
    """models: "shared" -> the one TextureVAE, or part name -> that part's; parts: the category's part names;
    fallback: the key serving a part without a model of its own; steps: key -> checkpoint step."""

    models: dict[str, TextureVAE]
    parts: tuple[str, ...]
    fallback: str = SHARED
    steps: dict[str, int] | None = None

    @classmethod
    def shared(cls, model: TextureVAE, parts: tuple[str, ...] | list[str], step: int | None = None) -> "TextureVAEs":
        """One TextureVAE for every part."""
        return cls({SHARED: model}, tuple(parts), SHARED, None if step is None else {SHARED: step})

    @property
    def per_part(self) -> bool:
        return SHARED not in self.models

    @property
    def config(self) -> TextureVAEConfig:
        """The sizes every model shares."""
        return next(iter(self.models.values())).config

    @property
    def checkpoint_step(self) -> int | dict[str, int] | None:
        """The shared model's checkpoint step, or part -> step with one model per part."""
        if self.steps is None:
            return None
        return dict(self.steps) if self.per_part else self.steps[SHARED]

    def key_of(self, part: int) -> str:
        """The key of the model serving part index `part`."""
        if not self.per_part:
            return SHARED
        name = self.parts[part]
        return name if name in self.models else self.fallback

    def of(self, part: int) -> TextureVAE:
        """The model that encodes and decodes part index `part`."""
        return self.models[self.key_of(part)]

    def groups(self, part_ids) -> list[tuple[str, np.ndarray]]:
        """(model key, positions into part_ids) for every model serving some of `part_ids` (P,), in first-use order."""
        keys = [self.key_of(int(p)) for p in part_ids]
        return [(k, np.array([i for i, x in enumerate(keys) if x == k])) for k in dict.fromkeys(keys)]

    def decoders(self, part_ids) -> list[tuple[TextureVAE, np.ndarray]]:
        """(model, positions into part_ids) for every model serving some of `part_ids` (P,), in first-use order."""
        return [(self.models[key], rows) for key, rows in self.groups(part_ids)]

    def _by_model(self, run, inputs, part_ids) -> tuple[np.ndarray, ...]:
        """run(model, per-part input of its parts) -> a tuple of per-part arrays, for every model serving some of
        `part_ids`, put back into part order. inputs: an array (P, ...) or a tuple of them."""
        out: tuple[np.ndarray, ...] | None = None
        for key, rows in self.groups(part_ids):
            mine = tuple(x[rows] for x in inputs) if isinstance(inputs, tuple) else inputs[rows]
            arrays = [np.asarray(x) for x in run(self.models[key], mine)]
            out = out or tuple(np.empty((len(part_ids),) + x.shape[1:], x.dtype) for x in arrays)
            for whole, x in zip(out, arrays):
                whole[rows] = x
        return cast(tuple[np.ndarray, ...], out)  # None only for no parts at all (empty part_ids)

    def reconstruct(self, patches: np.ndarray, part_ids) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """patches (P, 6, l, l, C) in [-1, 1] of parts `part_ids` (P,), each through its own model ->
        (decoded patches, index maps per level (P, H, W)) as `texture_vae.reconstruct`."""
        recon, *maps = self._by_model(_reconstructed, patches, part_ids)
        return recon, tuple(maps)

    def index_maps(self, patches: np.ndarray, part_ids) -> tuple[np.ndarray, ...]:
        """Index maps per level (P, H, W), as stored, of parts' patches (P, 6, l, l, C), each part by its own model."""
        return self._by_model(lambda m, x: _index_maps(*split_model(m), jnp.asarray(x)), patches, part_ids)

    def decode(self, maps: tuple[np.ndarray, ...], part_ids) -> np.ndarray:
        """Index maps per level (P, H, W), as stored, of parts `part_ids` -> their patches (P, 6, l, l, C) in
        [-1, 1], each part by its own model."""
        return self._by_model(lambda m, x: (_decode(*split_model(m), tuple(map(jnp.asarray, x))),), maps, part_ids)[0]

    def features(self, patches: np.ndarray, part_ids, vgg16: nnx.Module | None = None) -> np.ndarray:
        """Seed-texture features (P, F) of patches (P, 6, l, l, C) of parts `part_ids`, each part's by its own
        model (`seed_features`; with `vgg16` the models are not used)."""
        return self._by_model(lambda m, x: (seed_features(m, x, vgg16),), patches, part_ids)[0]


# jax.jit, not conv_jit: the sampler decodes in the same program as it samples (`tmnet_jax.sampling.phase`), with
# XLA's default convolutions, and a decode here must give the same patches
@partial(jax.jit, static_argnums=0)
def _decode(graphdef, params, extra, maps):
    return jnp.clip(model_of(graphdef, params, extra).decode_parts(maps), -1.0, 1.0)


@partial(conv_jit, static_argnums=0)
def _index_maps(graphdef, params, extra, patches):
    return model_of(graphdef, params, extra).encode_parts(patches).maps


def _reconstructed(model: TextureVAE, patches: np.ndarray) -> tuple[np.ndarray, ...]:
    recon, maps = reconstruct(model, patches)
    return (recon, *maps)
