"""Holes carried by alpha (`tmnet eval`'s "holes"): do generated and re-textured seed parts have the holes the
data has?

The seed part (a chair's back) is the part whose holes are counted, on its front patch
(`tmnet_jax.geometry.holes`):
- generated: the hole-count distribution of the generated shapes' seed parts against the training shapes';
  its total variation distance and each side's share of holey seed parts;
- textured: held-out shapes whose seed part has holes in the data, textured k times on their own boxes
  (unguided, the seed part's priors only): the share of textures that keep at least one hole, over all of them
  and for the held-out shape with the most transparent texels in its seed atlas (`most_holes`).
"""

from __future__ import annotations

from typing import Any

import jax
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.geometry.box import atlas_to_patches, transparent_fraction
from tmnet_jax.geometry.holes import (
    HOLE_PATCH,
    count_distribution,
    hole_count,
    total_variation,
    total_variation_floor,
)
from tmnet_jax.progress import Progress


def data_hole_count(dataset: Dataset, name: str, part: int) -> int | None:
    """Hole count of a prepared shape's part (None when the shape lacks it)."""
    if not dataset.geometry(name)["exists"][part]:
        return None
    return hole_count(atlas_to_patches(dataset.atlas(name, dataset.parts[part])))


def most_holes(dataset: Dataset, names: list[str], part: int) -> str:
    """The shape of `names` whose prepared `part` atlas has the largest fraction of transparent texels (the first
    on ties, or when none has the part)."""

    def holes(name: str) -> float:
        if not dataset.geometry(name)["exists"][part]:
            return -1.0
        return transparent_fraction(atlas_to_patches(dataset.atlas(name, dataset.parts[part])))

    return names[int(np.argmax([holes(n) for n in names]))]


def generated_holes(generated: list[dict[int, np.ndarray]], dataset: Dataset, part: int) -> dict[str, Any]:
    """Hole counts of generated seed parts against the training split's. generated: per generated shape, part
    index -> patches (6, l, l, C) in [-1, 1] (shapes without the part are left out). Returns {"part", "patch",
    "generated": `count_distribution`, "training": ..., "total_variation", "total_variation_floor": what as many
    draws from the training distribution itself would show (`total_variation_floor`)}."""
    ours = [hole_count(g[part]) for g in generated if part in g]
    data = [c for n in dataset.split("train") if (c := data_hole_count(dataset, n, part)) is not None]
    a, b = count_distribution(ours), count_distribution(data)
    return {
        "part": dataset.parts[part],
        "patch": HOLE_PATCH,
        "generated": a,
        "training": b,
        "total_variation": total_variation(a["counts"], b["counts"]),
        "total_variation_floor": total_variation_floor(data, len(ours)),
    }


def textured_holes(
    sample_seed, dataset: Dataset, names: list[str], part: int, k: int = 4, seed: int = 0, progress: bool = True
) -> dict[str, Any]:
    """The share of k textures per held-out holey shape (of names) whose seed part keeps a hole. sample_seed:
    (name, keys) -> the k seed-part patches (k, 6, l, l, C) in [-1, 1] drawn for that prepared shape. Returns
    {"shapes", "samples", "keep_fraction", "most_holes": {"shape", "data_holes", "kept", "of"}, "per_shape"}."""
    in_data = {n: data_hole_count(dataset, n, part) or 0 for n in names}
    holey = [n for n in names if in_data[n] > 0]
    rows = []
    bar = Progress(len(holey), label="holes kept", enabled=progress)
    keys = [jax.random.fold_in(jax.random.key(seed), j) for j in range(k)]
    for name in holey:
        counts = [hole_count(p) for p in sample_seed(name, keys)]
        rows.append({"shape": name, "data_holes": in_data[name], "sample_holes": counts})
        bar.update(1)
    bar.close()
    kept = [c > 0 for r in rows for c in r["sample_holes"]]
    report: dict[str, Any] = {
        "shapes": len(rows),
        "samples": k,
        "keep_fraction": float(np.mean(kept)) if kept else None,
        "per_shape": rows,
    }
    if rows:
        top = most_holes(dataset, holey, part)
        row = next(r for r in rows if r["shape"] == top)
        report["most_holes"] = {
            "shape": top,
            "data_holes": row["data_holes"],
            "kept": sum(c > 0 for c in row["sample_holes"]),
            "of": k,
        }
    return report
