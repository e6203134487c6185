"""`tmnet encode`: a trained TextureVAE's index maps of every part, for the priors.

Writes RUN/encoded/<shape>.npz per shape (the format `IndexMapSource` reads):
`parts` (P,) part indices of the present parts, `top` (P, 6 Ht, Wt) and
`bottom` (P, 6 Hb, Wb) index maps of the six patches stacked vertically
(patch 0 on top), `texture_features` (P, F) seed-texture features (default:
pooled z_e, F = 12 D; with a local VGG16 weights file: the authors' ImageNet
logits of the six premultiplied RGB patches, F = 6000) and `checkpoint_step`; plus RUN/encoded/index.json
(grids, codebook size, part names, splits, failures). Files are written
atomically; a second run skips shapes already encoded with the same checkpoint.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.fileio import atomic_write_json, atomic_write_npz
from tmnet_jax.geometry.box import atlas_to_patches
from tmnet_jax.models.texture_vae import texture_features
from tmnet_jax.progress import Progress
from tmnet_jax.train.state import model_of, split_model
from tmnet_jax.train.texture_vae import check_dataset, load_texture_vae

ENCODED = "encoded"
FORMAT = 1


@partial(jax.jit, static_argnums=0)
def _encode(graphdef, params, extra, patches):
    codes = model_of(graphdef, params, extra).encode(patches)
    return codes.top, codes.bottom, texture_features(codes)


@partial(jax.jit, static_argnums=0)
def _vgg_features_jit(graphdef, state, patches):
    from tmnet_jax.models.texture_features import seed_texture_features

    return seed_texture_features(patches, nnx.merge(graphdef, state))


def vgg_features(extractor, patches):
    """(P, 6, l, l, 4) in [-1, 1] -> (P, 6000) VGG16 logits of the premultiplied RGB patches."""
    graphdef, state = nnx.split(extractor)
    return _vgg_features_jit(graphdef, state, patches)


def _stack(maps: np.ndarray) -> np.ndarray:
    """(6P, H, W) per-patch maps -> (P, 6H, W), the six patches of a part stacked vertically."""
    six = maps.reshape(-1, 6, *maps.shape[1:])
    return six.reshape(six.shape[0], 6 * maps.shape[1], maps.shape[2])


def encode_dataset(workdir: str | Path, dataset: Dataset, out: str | Path | None = None, *, vgg16: str | Path | None = None,
                   vgg16_config=None, progress: bool = True) -> dict[str, Any]:
    """Encode every shape of the data set (all splits) with RUN/texture_vae's newest checkpoint.

    vgg16: a local VGG16 weights file (.npz of torchvision's state_dict, see
    `tmnet_jax.models.vgg16`): `texture_features` are then the authors' 6000 ImageNet
    logits per part instead of the pooled TextureVAE features; vgg16_config: its
    `VGG16Config` (default torchvision's).

    Returns the index (also written to OUT/index.json, OUT defaulting to RUN/encoded):
    {"format", "checkpoint_step", "top_shape", "bottom_shape", "n_codes", "feature_dim",
    "texture_features", "parts", "splits", "encoded", "skipped", "failed": [{"shape", "reason"}]}.
    """
    model, config, step = load_texture_vae(workdir)
    extractor = None
    if vgg16 is not None:
        from tmnet_jax.models.vgg16 import VGG16Config, load_vgg16

        extractor = load_vgg16(vgg16, vgg16_config or VGG16Config())
    check_dataset(config, dataset)
    out = Path(out) if out is not None else Path(workdir) / ENCODED
    out.mkdir(parents=True, exist_ok=True)
    graphdef, params, extra = split_model(model)
    hb, ht = config.texture_vae.grid(dataset.l)
    splits = {name: dataset.split(name) for name in ("train", "test")}
    index: dict[str, Any] = {
        "format": FORMAT, "checkpoint_step": step, "top_shape": [6 * ht, ht], "bottom_shape": [6 * hb, hb],
        "n_codes": config.texture_vae.n_codes,
        "feature_dim": 6 * extractor.config.classes if extractor else 12 * config.texture_vae.code_dim,
        "texture_features": "vgg16" if extractor else "texture_vae",
        "parts": dataset.parts, "splits": splits, "encoded": 0, "skipped": 0, "failed": [],
    }
    shapes = [s for names in splits.values() for s in names]
    bar = Progress(len(shapes), "encode", enabled=progress)
    for shape in shapes:
        target = out / f"{shape}.npz"
        if target.exists():
            try:
                with np.load(target, allow_pickle=False) as old:
                    if int(old["checkpoint_step"]) == step:
                        index["skipped"] += 1
                        bar.update(1)
                        continue
            except (OSError, ValueError, KeyError):
                pass  # unreadable or from another format: encode it again
        try:
            exists = dataset.geometry(shape)["exists"]
            part_ids = np.flatnonzero(exists)
            patches = np.stack([atlas_to_patches(dataset.atlas(shape, dataset.parts[i])) for i in part_ids])
        except Exception as exc:  # a bad shape is reported and skipped; the rest goes on
            index["failed"].append({"shape": shape, "reason": f"{type(exc).__name__}: {exc}"})
            bar.update(1)
            continue
        flat = patches.reshape((-1,) + patches.shape[2:]).astype(np.float32) / 127.5 - 1.0
        top, bottom, features = (np.asarray(x) for x in _encode(graphdef, params, extra, flat))
        if extractor is not None:
            features = np.asarray(vgg_features(extractor, jnp.asarray(patches.astype(np.float32) / 127.5 - 1.0)))
        atomic_write_npz(target, parts=part_ids.astype(np.int32), top=_stack(top).astype(np.int16),
                         bottom=_stack(bottom).astype(np.int16), texture_features=features.astype(np.float32),
                         checkpoint_step=np.int64(step))
        index["encoded"] += 1
        bar.update(1)
    bar.close()
    atomic_write_json(out / "index.json", index)
    return index
