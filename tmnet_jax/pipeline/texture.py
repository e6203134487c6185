"""`tmnet texture`: shape-conditioned texturing of a given untextured shape.

The shape (a raw shape folder: one mesh per semantic part, named after the
category's part list; textures, if any, are ignored) is converted to the box
representation (registration, ACAP features, structure codes), each part's
geometry is encoded by its PartVAE, and K textures are sampled with the run's
priors (seed part first, the others conditioned on it). Result k goes to
OUT/<shape>_<k>/ (as in `tmnet generate`: GLB, OBJ, renders, structure.json),
OUT/index.html shows them all, OUT/summary.json holds the settings, timings and
the diversity of the K results (mean pairwise 1 - SSIM over the rendered views).
"""

from __future__ import annotations

import itertools
import time
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.data.raw import load_raw_shape
from tmnet_jax.errors import ShapeError
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.assembly import symmetric_pairs
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.metrics import render_ssim
from tmnet_jax.geometry.shape import build_box_shape
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.pipeline.gallery import write_gallery
from tmnet_jax.pipeline.generate import (gallery_item, holes_summary, mirror_shared, textured_parts, transparent_fractions,
                                         write_textured)
from tmnet_jax.progress import Progress
from tmnet_jax.sampling.textures import TextureModel, geometry_vectors
from tmnet_jax.train.part_vae import load_part_vaes


def pairwise_diversity(renders: list[list[np.ndarray]]) -> float:
    """Mean over pairs of results and over views of 1 - SSIM; renders[k][v] is result k's view v."""
    pairs = list(itertools.combinations(range(len(renders)), 2))
    if not pairs:
        return 0.0
    return float(np.mean([1.0 - render_ssim(renders[a][v], renders[b][v]) for a, b in pairs for v in range(len(renders[a]))]))


def texture_shape(workdir: str | Path, shape_dir: str | Path, num: int, out: str | Path, *, seed: int = 0,
                  temperature: float = 1.0, vgg16: str | Path | None = None, views: int = 12, size: int = 256,
                  share_mirrored: bool = True, progress: bool = True) -> dict[str, Any]:
    """Sample `num` textures for the shape in `shape_dir` into `out` (see the module docstring); returns the summary.
    share_mirrored: the second part of each mirror pair (from the shape's structure codes) takes its partner's
    texture, as in `generate`."""
    import jax

    if num < 1:
        raise ShapeError(f"--num must be at least 1, got {num}")
    vaes = load_part_vaes(workdir)
    textures = TextureModel.load(workdir, vgg16=vgg16)
    category = get_category(vaes.config.category)
    shape_dir = Path(shape_dir)
    meshes = load_raw_shape(shape_dir, category.name)
    if category.seed not in meshes:
        raise ShapeError(f"{shape_dir}: no {category.seed} part; the seed part's texture conditions every other part")
    t0 = time.perf_counter()
    boxed = build_box_shape(meshes, category.name, shape_dir.name)
    n, box = category.num_parts, boxed.box
    exists = np.zeros(n, bool)
    vertices = np.zeros((n, box.num_vertices, 3))
    features = np.zeros((n, box.num_vertices, 9), np.float32)
    for name, part in boxed.parts.items():
        i = category.part_index(name)
        exists[i], vertices[i] = True, part.vertices
        features[i] = vaes.normalizer.normalize(part.features)
    registration_seconds = time.perf_counter() - t0
    latents = vaes.encode(features, exists)
    vectors = geometry_vectors(textures.config.prior_geometry, exists, latents, features, boxed.structure)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    key = jax.random.key(seed)
    layout = StructureLayout(n)
    structure = {category.parts[i]: {"center": boxed.structure[i, layout.center].tolist()} for i in np.flatnonzero(exists)}
    shared = mirror_shared(symmetric_pairs(boxed.structure, exists), exists) if share_mirrored else {}
    names, renders, seconds, items, transparent = [], [], [], [], []
    bar = Progress(num, label="texture", enabled=progress)
    for k in range(num):
        t1 = time.perf_counter()
        drawn = textures.sample_shape(vectors, jax.random.fold_in(key, k), temperature, shared)
        parts = textured_parts(vertices, drawn, category.name, textures.config.l)
        name = f"{shape_dir.name}_{k}"
        transparent.append(transparent_fractions(drawn, category.name))
        record = {"parts": structure, "transparent": transparent[-1],
                  "texture_from": {category.parts[t]: category.parts[s] for t, s in shared.items()}}
        renders.append(write_textured(out / name, parts, {"structure.json": record}, views, size))
        names.append(name)
        items.append(gallery_item(name, f"texture {k}"))
        seconds.append(time.perf_counter() - t1)
        bar.update(1)
    bar.close()
    write_gallery(out, f"tmnet texture: {num} textures of {shape_dir.name} ({workdir}, seed {seed})", items)
    summary = {"workdir": str(workdir), "shape": str(shape_dir), "num": num, "seed": seed, "temperature": temperature,
               "results": names, "parts": [category.parts[i] for i in np.flatnonzero(exists)],
               "registration_seconds": registration_seconds, "seconds_per_texture": seconds,
               "diversity_1_minus_ssim": pairwise_diversity(renders), "holes": holes_summary(transparent)}
    atomic_write_json(out / "summary.json", summary)
    return summary
