"""The encoded index maps of a run (RUN/encoded/): their one reader and writer.

RUN/encoded/<shape>.npz, one per shape:
    parts (P,) int32              part indices of the shape's present parts
    top (P, 6 Ht, Wt) int16       top index maps of the six patches, stacked vertically (patch 0 on top);
                                  with `texture_vae.layout = "atlas"`, the whole atlas's map (P, 3 Ht, 4 Ht)
    middle (P, 3 Hm, 4 Hm) int16  atlases only: the middle level's maps
    bottom (P, 6 Hb, Wb) int16    bottom index maps, stacked the same way (atlases: (P, 3 Hb, 4 Hb))
    texture_features (P, F) f32   seed-texture features (`tmnet_jax.models.texture_features.seed_features`)
    checkpoint_step () int64      the TextureVAE checkpoint that encoded them (one model per part: the newest step)
    settings () str               fingerprint of what made them (checkpoint, feature kind, the shape's data files)

RUN/encoded/index.json: {"format", "checkpoint_step" (part -> step with one TextureVAE per part),
"levels" (coarsest first), "top_shape", ("middle_shape"), "bottom_shape", "n_codes",
"feature_dim", "texture_features" ("texture_vae" or "vgg16"), "parts", "splits", "encoded",
"skipped", "failed"}. Files are written atomically.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.data.dataset import DatasetError
from tmnet_jax.fileio import DamagedFileError, atomic_write_json, atomic_write_npz, read_json, read_npz

FORMAT = 1
INDEX = "index.json"


def shape_path(encoded: str | Path, shape: str) -> Path:
    """ENCODED/<shape>.npz."""
    return Path(encoded) / f"{shape}.npz"


def write_encoded_shape(
    encoded: str | Path,
    shape: str,
    parts: np.ndarray,
    maps: dict[str, np.ndarray],
    texture_features: np.ndarray,
    checkpoint_step: int | dict[str, int],
    settings: str = "",
) -> Path:
    """Write one shape's maps: parts (P,), maps level -> (P, H, W) in the stored layout (top and bottom, and middle
    for atlases), texture_features (P, F); settings: the fingerprint a resume compares (`encoded_settings`)."""
    path = shape_path(encoded, shape)
    step = max(checkpoint_step.values()) if isinstance(checkpoint_step, dict) else checkpoint_step
    atomic_write_npz(
        path,
        parts=np.asarray(parts).astype(np.int32),
        **{level: np.asarray(m).astype(np.int16) for level, m in maps.items()},
        texture_features=np.asarray(texture_features).astype(np.float32),
        checkpoint_step=np.int64(step),
        settings=np.array(settings),
    )
    return path


def read_encoded_shape(encoded: str | Path, shape: str, keys: list[str] | None = None) -> dict[str, np.ndarray]:
    """The arrays of ENCODED/<shape>.npz (all, or `keys`); DatasetError naming the file when it is missing."""
    path = shape_path(encoded, shape)
    if not path.exists():
        raise DatasetError(f"{path}: missing; run `tmnet encode` again for this data set")
    return read_npz(path, keys)


def encoded_settings(encoded: str | Path, shape: str) -> str | None:
    """The settings fingerprint a shape was encoded with, after reading every array (so the zip CRC-32 of each
    is checked); None when the file is missing, damaged or from before fingerprints: encode it again."""
    path = shape_path(encoded, shape)
    if not path.exists():
        return None
    try:
        return str(read_npz(path)["settings"])
    except (DamagedFileError, KeyError):
        return None


def read_index(encoded: str | Path) -> dict[str, Any]:
    """ENCODED/index.json (written by `tmnet encode`)."""
    return read_json(Path(encoded) / INDEX, "missing; run `tmnet encode --workdir RUN --data DATASET` first")


def write_index(encoded: str | Path, index: dict[str, Any]) -> Path:
    path = Path(encoded) / INDEX
    atomic_write_json(path, index)
    return path
