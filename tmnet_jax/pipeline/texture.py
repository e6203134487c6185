"""`tmnet texture`: shape-conditioned texturing of a given untextured shape.

The shape (a raw shape folder: one mesh per semantic part, named after the
category's part list; textures, if any, are ignored) is converted to the box
representation (registration, ACAP features, structure codes), each part's
geometry is encoded by its PartVAE, and K textures are sampled with the run's
priors (seed part first, the others conditioned on it; `Run.texture_one`).
Result k goes to OUT/<shape>_<k>/ (a textured result folder, as in `tmnet
generate`), OUT/index.html shows them all, OUT/summary.json holds the settings,
timings and the diversity of the K results (mean pairwise 1 - SSIM over the views).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.metrics import render_ssim
from tmnet_jax.inference import load_run
from tmnet_jax.pipeline.render_compare import render_lpips
from tmnet_jax.pipeline.results import gallery_item, holes_summary, write_gallery, write_summary, write_textured
from tmnet_jax.progress import Progress


def pairwise_diversity(renders: list[list[np.ndarray]]) -> float:
    """Mean over pairs of results and over views of 1 - SSIM; renders[k][v] is result k's view v."""
    pairs = list(itertools.combinations(range(len(renders)), 2))
    if not pairs:
        return 0.0
    return float(
        np.mean([1.0 - render_ssim(renders[a][v], renders[b][v]) for a, b in pairs for v in range(len(renders[a]))])
    )


def pairwise_lpips(renders: list[list[np.ndarray]], model) -> float:
    """Mean over pairs of results and over views of the LPIPS distance (`tmnet_jax.models.lpips.LPIPS`);
    renders[k][v] is result k's view v, (H, W, 3) uint8 with H, W >= 16."""
    pairs = list(itertools.combinations(range(len(renders)), 2))
    if not pairs:
        return 0.0
    return float(np.mean([render_lpips(model, renders[a], renders[b]).mean() for a, b in pairs]))


def texture_shape(
    workdir: str | Path,
    shape_dir: str | Path,
    num: int,
    out: str | Path,
    *,
    seed: int = 0,
    temperature: float = 1.0,
    vgg16: str | Path | None = None,
    views: int = 12,
    size: int = 256,
    share_mirrored: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Sample `num` textures for the shape in `shape_dir` into `out` (see the module docstring); returns the summary.
    share_mirrored: the second part of each mirror pair (from the shape's structure codes) takes its partner's
    texture, as in `generate`."""
    if num < 1:
        raise ShapeError(f"--num must be at least 1, got {num}")
    run = load_run(workdir, vgg16=vgg16)
    shape = run.boxed_input(shape_dir)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    names, renders, seconds, items, transparent = [], [], [], [], []
    bar = Progress(num, label="texture", enabled=progress)
    for k in range(num):
        t1 = time.perf_counter()
        result = run.texture_one(shape, k, seed, temperature, share_mirrored)
        renders.append(write_textured(out / result.name, result, views, size))
        transparent.append(result.record["transparent"])
        names.append(result.name)
        items.append(gallery_item(result.name, f"texture {k}"))
        seconds.append(time.perf_counter() - t1)
        bar.update(1)
    bar.close()
    write_gallery(out, f"tmnet texture: {num} textures of {shape.name} ({workdir}, seed {seed})", items)
    summary = {
        "workdir": str(workdir),
        "shape": str(shape_dir),
        "num": num,
        "seed": seed,
        "temperature": temperature,
        "results": names,
        "parts": [run.part_names[i] for i in np.flatnonzero(shape.exists)],
        "registration_seconds": shape.registration_seconds,
        "seconds_per_texture": seconds,
        "diversity_1_minus_ssim": pairwise_diversity(renders),
        "holes": holes_summary(transparent),
    }
    write_summary(out, summary)
    return summary
