"""`tmnet eval`: the paper's evaluation of a trained run on a data set (docs/evaluation.md).

- autoencoding: every test shape's textured boxes (registered boxes + baked
  atlases) against its reconstruction (geometry through the PartVAEs and the
  SP-VAE posterior mean, each part's texture through the TextureVAE), rendered
  from the 12 evaluation viewpoints under the input's normalisation; SSIM per view;
- texture: held-out PSNR, alpha accuracy, perplexity, seams of the TextureVAE;
- priors: held-out NLL in bits per token of the four priors against a unigram baseline;
- diversity of shape-conditioned texturing: for test shapes, K sampled textures
  on the shape's own boxes, mean pairwise 1 - SSIM over the views (LPIPS needs
  pretrained weights: not computed, and the report says so);
- novelty: generated shapes' nearest training shape by Chamfer distance on
  1,024 surface points.

Returns (and writes to the JSON path) one dict holding every metric.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.box import atlas_to_patches, template_box, texels_to_unit
from tmnet_jax.geometry.export import box_part_mesh
from tmnet_jax.geometry.render import render_views, unit_cube_normalization
from tmnet_jax.models.texture_vae import reconstruct
from tmnet_jax.pipeline.fidelity import compare_renders
from tmnet_jax.pipeline.geometry_eval import novelty
from tmnet_jax.pipeline.stage_eval import evaluate_prior, evaluate_texture_vae
from tmnet_jax.pipeline.texture import pairwise_diversity, pairwise_lpips
from tmnet_jax.progress import Progress
from tmnet_jax.runs.layout import PRIOR_LEVELS, PRIOR_PARTS, RunLayout
from tmnet_jax.runs.restore import load_prior
from tmnet_jax.runs.sources import prior_sources
from tmnet_jax.sampling.geometry import GeometryModel
from tmnet_jax.sampling.textures import TextureModel, geometry_vectors, textured_parts


def autoencoding(
    geometry: GeometryModel,
    textures: TextureModel,
    dataset: Dataset,
    workdir,
    names: list[str],
    views: int = 12,
    size: int = 256,
    progress: bool = True,
) -> dict[str, Any]:
    """12-view SSIM between input textured boxes and their reconstruction, per shape and overall."""
    latents = RunLayout(workdir).read_part_latents()
    box = template_box(dataset.category, dataset.l)
    parts = dataset.parts
    rows = []
    bar = Progress(len(names), label="autoencode", enabled=progress)
    for name in names:
        g = dataset.geometry(name)
        present = np.flatnonzero(g["exists"])
        atlases = {int(p): dataset.atlas(name, parts[p]) for p in present}
        original = [box_part_mesh(g["vertices"][p], atlases[p], box, parts[p]) for p in atlases]
        z = geometry.encode(latents[name][None], g["structure"][None].astype(np.float32))
        decoded = geometry.decode(z)[0]
        patches = texels_to_unit(np.stack([atlas_to_patches(atlases[p]) for p in atlases]))
        recon = dict(zip(atlases, reconstruct(textures.texture_vae, patches)[0]))
        drawn = {int(p): {"patches": recon[p] if p in recon else recon[0]} for p in np.flatnonzero(decoded.exists)}
        rebuilt = list(textured_parts(decoded.shape.vertices, drawn, dataset.category, dataset.l).values())
        ssims, _, _ = compare_renders(original, rebuilt, views, size)
        rows.append({"shape": name, "ssim": float(np.mean(ssims)), "view_ssim": ssims})
        bar.update(1)
    bar.close()
    return {"shapes": len(rows), "ssim": float(np.mean([r["ssim"] for r in rows])), "per_shape": rows}


def texturing_diversity(
    textures: TextureModel,
    geometry: GeometryModel,
    dataset: Dataset,
    workdir,
    names: list[str],
    k: int = 4,
    seed: int = 0,
    views: int = 12,
    size: int = 128,
    progress: bool = True,
    lpips=None,
) -> dict[str, Any]:
    """Mean pairwise 1 - SSIM of k textures sampled for each shape's own boxes and geometry, and with an
    LPIPS model (`tmnet_jax.models.lpips.load_lpips`) their mean pairwise LPIPS (Table 4's measure)."""
    latents = RunLayout(workdir).read_part_latents()
    kind = textures.config.prior_geometry
    values, perceptual = [], []
    bar = Progress(len(names), label="diversity", enabled=progress)
    for name in names:
        g = dataset.geometry(name)
        exists = g["exists"].astype(bool)
        features = dataset.normalizer.normalize(g["features"]).astype(np.float32)
        vectors = geometry_vectors(kind, exists, latents[name], features, g["structure"])
        renders = []
        for j in range(k):
            drawn = textures.sample_shape(vectors, jax.random.fold_in(jax.random.key(seed), j))
            meshes = list(textured_parts(g["vertices"], drawn, dataset.category, dataset.l).values())
            norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
            renders.append(render_views(meshes, views=views, size=size, normalization=norm))
        values.append(pairwise_diversity(renders))
        if lpips is not None:
            perceptual.append(pairwise_lpips(renders, lpips))
        bar.update(1)
    bar.close()
    report = {
        "shapes": len(values),
        "textures_per_shape": k,
        "mean_1_minus_ssim": float(np.mean(values)),
        "per_shape": dict(zip(names, values)),
        "lpips": float(np.mean(perceptual)) if perceptual else None,
    }
    if lpips is None:
        report["lpips_note"] = "pass --lpips WEIGHTS.npz (VGG16 + LPIPS v0.1 heads, see docs/evaluation.md)"
    else:
        report["lpips_per_shape"] = dict(zip(names, perceptual))
    return report


def evaluate_run(
    workdir: str | Path,
    dataset: Dataset,
    json_path: str | Path | None = None,
    *,
    views: int = 12,
    size: int = 256,
    max_shapes: int | None = None,
    diversity_shapes: int = 4,
    diversity_k: int = 4,
    generated: int = 32,
    seed: int = 0,
    vgg16=None,
    lpips: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every metric of the module docstring on the data set's test split; written to json_path when given.
    lpips: a local LPIPS weights file (`tmnet_jax.models.lpips`): diversity then reports LPIPS too."""
    t0 = time.perf_counter()
    lpips_model = None
    if lpips is not None:  # first: a bad weights file is an error before minutes of evaluation
        from tmnet_jax.models.lpips import load_lpips

        lpips_model = load_lpips(lpips)
    geometry = GeometryModel.load(workdir)
    textures = TextureModel.load(workdir, vgg16=vgg16)
    test = dataset.split("test")[: max_shapes or None]
    report: dict[str, Any] = {"workdir": str(workdir), "data": str(dataset.root), "split": "test", "views": views}
    report["autoencoding"] = autoencoding(geometry, textures, dataset, workdir, test, views, size, progress)
    report["texture"] = evaluate_texture_vae(textures.texture_vae, dataset, "test")
    priors = {}
    for level in PRIOR_LEVELS:
        for part in PRIOR_PARTS:
            model, config, _ = load_prior(workdir, level, part)
            _, train, held_out = prior_sources(workdir, dataset, level, part, geometry=config.prior_geometry)
            priors[f"{level}_{part}"] = evaluate_prior(model, train, held_out) if held_out is not None else None
    report["priors"] = priors
    report["diversity"] = texturing_diversity(
        textures,
        geometry,
        dataset,
        workdir,
        test[:diversity_shapes],
        diversity_k,
        seed,
        views,
        min(size, 128),
        progress,
        lpips_model,
    )
    z = geometry.sample_latents(generated, seed=seed)
    samples = [geometry.decode(z[i : i + 1])[0] for i in range(generated)]
    report["novelty"] = novelty(samples, dataset, progress=progress)
    report["seconds"] = time.perf_counter() - t0
    if json_path is not None:
        atomic_write_json(json_path, report)
    return report
