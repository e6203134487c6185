"""`tmnet encode`: a trained TextureVAE's index maps of every part, for the priors.

Writes RUN/encoded/<shape>.npz per shape and RUN/encoded/index.json in the
format of `tmnet_jax.runs.encoded` (grids, codebook size, part names, splits,
failures). The seed-texture features are `seed_features`: pooled z_e
(F = 12 D) by default, with a local VGG16 weights file the authors' ImageNet
logits of the six premultiplied RGB patches (F = 6000). A second run skips
a shape whose maps are intact and were made with the same checkpoint, features
and data files (its fingerprint); any other is encoded again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import read_json
from tmnet_jax.geometry.box import atlas_to_patches, texels_to_unit
from tmnet_jax.progress import Progress
from tmnet_jax.resume import fingerprint
from tmnet_jax.runs.config import check_dataset
from tmnet_jax.runs.encoded import FORMAT, encoded_settings, write_encoded_shape, write_index
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.restore import load_texture_vaes


def _shape_settings(dataset: Dataset, shape: str, index: dict[str, Any]) -> str:
    """The fingerprint of what one shape's maps depend on: the checkpoint, the feature kind and the shape's files
    (their checksums in summary.json, or the files' sizes and times in a data set from before checksums)."""
    folder = dataset.shape_dir(shape)
    try:
        files = read_json(folder / "summary.json", "missing").get("files")
    except (TmnetError, AttributeError):
        files = None
    if not isinstance(files, dict):
        files = {p.name: [p.stat().st_size, p.stat().st_mtime_ns] for p in sorted(folder.glob("*")) if p.is_file()}
    keys = ("checkpoint_step", "texture_features", "feature_dim", "n_codes")
    return fingerprint({k: index[k] for k in keys} | {"files": files})


def encode_dataset(
    workdir: str | Path,
    dataset: Dataset,
    out: str | Path | None = None,
    *,
    vgg16: str | Path | None = None,
    vgg16_config=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Encode every shape of the data set (all splits) with RUN/texture_vae's newest checkpoint (with one
    TextureVAE per part, each part with its own; `checkpoint_step` is then part -> step).

    vgg16: a local VGG16 weights file (.npz of torchvision's state_dict, see
    `tmnet_jax.models.vgg16`): `texture_features` are then the authors' 6000 ImageNet
    logits per part instead of the pooled TextureVAE features; vgg16_config: its
    `VGG16Config` (default torchvision's).

    Returns the index (also written to OUT/index.json, OUT defaulting to RUN/encoded):
    {"format", "checkpoint_step", "levels", "top_shape", ("middle_shape",) "bottom_shape", "n_codes", "feature_dim",
    "texture_features", "parts", "splits", "encoded", "skipped", "failed": [{"shape", "reason"}]}.
    """
    vaes, config = load_texture_vaes(workdir)
    step = vaes.checkpoint_step
    extractor = None
    if vgg16 is not None:
        from tmnet_jax.models.vgg16 import VGG16Config, load_vgg16

        extractor = load_vgg16(vgg16, vgg16_config or VGG16Config())
    check_dataset(config, dataset)
    out = Path(out) if out is not None else RunLayout(workdir).encoded_dir
    out.mkdir(parents=True, exist_ok=True)
    grids = config.texture_vae.map_shapes(dataset.l)
    splits = {name: dataset.split(name) for name in ("train", "test")}
    index: dict[str, Any] = {
        "format": FORMAT,
        "checkpoint_step": step,
        "levels": list(grids),
        **{f"{level}_shape": list(hw) for level, hw in grids.items()},
        "n_codes": config.texture_vae.n_codes,
        "feature_dim": 6 * extractor.config.classes if extractor else 12 * config.texture_vae.code_dim,
        "texture_features": "vgg16" if extractor else "texture_vae",
        "parts": dataset.parts,
        "splits": splits,
        "encoded": 0,
        "skipped": 0,
        "failed": [],
    }
    shapes = [s for names in splits.values() for s in names]
    bar = Progress(len(shapes), "encode", enabled=progress)
    for shape in shapes:
        settings = _shape_settings(dataset, shape, index)
        if encoded_settings(out, shape) == settings:
            index["skipped"] += 1
            bar.update(1)
            continue
        try:
            exists = dataset.geometry(shape)["exists"]
            part_ids = np.flatnonzero(exists)
            patches = np.stack(
                [texels_to_unit(atlas_to_patches(dataset.atlas(shape, dataset.parts[i]))) for i in part_ids]
            )
        except Exception as exc:  # a bad shape is reported and skipped; the rest goes on
            index["failed"].append({"shape": shape, "reason": f"{type(exc).__name__}: {exc}"})
            bar.update(1)
            continue
        maps = dict(zip(grids, vaes.index_maps(patches, part_ids)))
        features = vaes.features(patches, part_ids, extractor)
        write_encoded_shape(out, shape, part_ids, maps, features, step, settings)
        index["encoded"] += 1
        bar.update(1)
    bar.close()
    write_index(out, index)
    return index
