"""A prepared shape's reference (ground-truth) textured parts, keyed by part index: the raw folder's
textured meshes the data set was prepared from when there is one (rebuilt for an augmented copy, see
data/augment.py), else the data set's textured boxes.

The evaluation renders against them, and the image-condition stage renders its guide images from them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from tmnet_jax.data.augment import augmented_parts, base_name, variant_of
from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.data.raw import load_raw_textured
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.export import box_part_mesh
from tmnet_jax.geometry.textured import TexturedMesh


def textured_boxes(dataset: Dataset, name: str) -> dict[int, TexturedMesh]:
    """A prepared shape's textured boxes (registered box + baked atlas) by present part index."""
    g = dataset.geometry(name)
    box = template_box(dataset.category, dataset.l)
    parts = dataset.parts
    return {
        int(p): box_part_mesh(g["vertices"][p], dataset.atlas(name, parts[p]), box, parts[p])
        for p in np.flatnonzero(g["exists"])
    }


def reference_parts(
    dataset: Dataset, reference: str | Path | None = None
) -> tuple[Callable[[str], dict[int, TexturedMesh]], str]:
    """(shape name -> its reference parts by part index, what they are): the raw folder's textured meshes
    (`reference`, else the folder the manifest records) when there is one, else `textured_boxes`."""
    try:
        raw = dataset.raw_folder(reference)
    except DatasetError:
        if reference is not None:
            raise
        return (lambda name: textured_boxes(dataset, name)), "textured boxes (the manifest names no raw folder)"
    parts = dataset.parts

    def of(name: str) -> dict[int, TexturedMesh]:
        loaded = load_raw_textured(raw / base_name(name), dataset.category)
        return {parts.index(p): m for p, m in augmented_parts(loaded, variant_of(name), dataset.category).items()}

    return of, f"ground truth: {raw}"
