"""The TextureVAEs of a run as one object: one model shared by every part, or one per part (the
paper's Algorithm 1), and which model encodes and decodes each part (restored by
`tmnet_jax.runs.restore.load_texture_vaes`).

With one model per part, each part's index maps are in its own codebook. A part that had no
training data has no model of its own and is served by the seed part's (`fallback`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from flax import nnx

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

    def reconstruct(self, patches: np.ndarray, part_ids) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """patches (P, 6, l, l, C) in [-1, 1] of parts `part_ids` (P,), each through its own model ->
        (decoded patches, top (P*6, Ht, Wt), bottom (P*6, Hb, Wb)) as `texture_vae.reconstruct`."""
        recon = np.empty(patches.shape, np.float32)
        top = bottom = None
        for key, rows in self.groups(part_ids):
            r, t, b = reconstruct(self.models[key], patches[rows])
            if top is None:
                top = np.empty((len(patches), 6) + t.shape[1:], t.dtype)
                bottom = np.empty((len(patches), 6) + b.shape[1:], b.dtype)
            recon[rows] = r
            top[rows] = t.reshape((len(rows), 6) + t.shape[1:])
            bottom[rows] = b.reshape((len(rows), 6) + b.shape[1:])
        return recon, top.reshape((-1,) + top.shape[2:]), bottom.reshape((-1,) + bottom.shape[2:])

    def features(self, patches: np.ndarray, part_ids, vgg16: nnx.Module | None = None) -> np.ndarray:
        """Seed-texture features (P, F) of patches (P, 6, l, l, C) of parts `part_ids`, each part's by its own
        model (`seed_features`; with `vgg16` the models are not used)."""
        out = None
        for key, rows in self.groups(part_ids):
            f = seed_features(self.models[key], patches[rows], vgg16)
            out = np.empty((len(patches), f.shape[1]), f.dtype) if out is None else out
            out[rows] = f
        return out
