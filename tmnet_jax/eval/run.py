"""`tmnet eval`: the paper's evaluation of a trained run on a data set (docs/evaluation.md).

- autoencoding (Table 2): every test shape through the PartVAEs, the SP-VAE posterior
  mean and the TextureVAE, rendered from the protocol's views against its ground-truth
  mesh under the same lighting: SSIM without colour (alpha only), SSIM of the colour
  renders, and LPIPS with the LPIPS weights;
- texture: held-out PSNR, alpha accuracy, perplexity, seams of the TextureVAE;
- priors: held-out NLL in bits per token of the four priors against a unigram baseline;
- diversity (Table 4): for test shapes, K sampled textures on the shape's own boxes,
  mean pairwise LPIPS (with its weights) and 1 - SSIM over the views;
- generation (Table 3): FID and KID of renders of N generated textured shapes against
  renders of the training shapes (with the FID Inception weights; always also on the
  run's own TextureVAE features, labelled as not comparable with the paper);
- novelty (Fig 11): each generated shape's nearest training shape by Chamfer distance on
  1,024 surface points and by 6-view SSIM;
- holes: the hole counts of generated seed parts against the training ones', and the share of
  re-texturings of held-out holey shapes that keep holes (`tmnet_jax.eval.holes`);
- part_consistency (Fig 21): the seed colour distance of generated shapes against the held-out
  shapes'; kid.texture_vae_kid_held_out: KID on TextureVAE features of generated and of
  training parts, each against the held-out parts;
- image_guided (Fig 16, runs with image-guided priors): guided against unguided texturing of held-out shapes
  in the view of a render of their ground truth (`tmnet_jax.eval.guided`).

Returns (and writes to the JSON path) one dict holding every metric, each with its protocol.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.references import reference_parts
from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.config import EvalConfig
from tmnet_jax.eval.diversity import pairwise_diversity, pairwise_lpips
from tmnet_jax.eval.generation import (
    NOT_COMPARABLE,
    data_coherence,
    distances,
    fid_kid,
    novelty_ssim,
    seed_coherence,
    texture_vae_distances,
    texture_vae_features,
    training_boxes,
    training_patches,
)
from tmnet_jax.eval.geometry import describe, novelty
from tmnet_jax.eval.guided import evaluate_image_guided, run_latents, shape_vectors
from tmnet_jax.eval.holes import generated_holes, textured_holes
from tmnet_jax.eval.render_compare import RenderProtocol, compare_to_reference, summarise
from tmnet_jax.eval.stages import evaluate_prior, evaluate_texture_vae
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.render import render_views, unit_cube_normalization
from tmnet_jax.inference.run import Run, load_run
from tmnet_jax.inference.shapes import TexturedShape
from tmnet_jax.models.fid_inception import load_fid_inception
from tmnet_jax.models.lpips import load_lpips
from tmnet_jax.progress import Progress
from tmnet_jax.runs.layout import RunLayout, prior_stage
from tmnet_jax.runs.restore import load_prior
from tmnet_jax.runs.sources import prior_sources
from tmnet_jax.sampling.options import SamplingOptions
from tmnet_jax.sampling.textures import textured_parts

LPIPS_MISSING = "no LPIPS weights: pass --lpips WEIGHTS.npz (VGG16 + LPIPS v0.1 heads, see docs/evaluation.md)"
FID_MISSING = (
    "no FID Inception weights: pass --fid-weights WEIGHTS.npz (pytorch-fid's pt_inception-2015-12-05, converted; "
    "see docs/evaluation.md)"
)


def reference_shapes(dataset: Dataset, reference: str | Path | None = None):
    """(function name -> the shape's reference part meshes in part order, what they are): see
    `tmnet_jax.data.references.reference_parts`."""
    of, source = reference_parts(dataset, reference)
    return (lambda name: list(of(name).values())), source


def autoencoding(
    run: Run,
    dataset: Dataset,
    names: list[str],
    protocol: RenderProtocol,
    reference: str | Path | None = None,
    lpips=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Table 2: each test shape through the PartVAEs, the SP-VAE posterior mean and the TextureVAE (a run with
    or without priors), against its ground-truth mesh (`reference_shapes`) by `compare_to_reference` (alpha and
    colour SSIM, LPIPS)."""
    geometry, texture_vaes = run.geometry, run.texture_vaes
    latents = RunLayout(run.workdir).read_part_latents()
    reference_of, source = reference_shapes(dataset, reference)
    rows = []
    bar = Progress(len(names), label="autoencode", enabled=progress)
    for name in names:
        g = dataset.geometry(name)
        z = geometry.encode(latents[name][None], g["structure"][None].astype(np.float32))
        decoded = geometry.decode(z)[0]
        patches = training_patches(dataset, name)
        present = np.flatnonzero(g["exists"])
        recon = dict(zip(present.tolist(), texture_vaes.reconstruct(patches, present)[0]))
        first = next(iter(recon.values()))  # a part the decoder adds has no input texture: the first part's
        drawn = {int(p): {"patches": recon.get(int(p), first)} for p in np.flatnonzero(decoded.exists)}
        rebuilt = list(textured_parts(decoded.shape.vertices, drawn, dataset.category, dataset.l).values())
        rows.append({"shape": name} | compare_to_reference(reference_of(name), rebuilt, protocol, lpips))
        bar.update(1)
    bar.close()
    report = summarise(rows) | {"protocol": protocol.record(reference=source), "per_shape": rows}
    if lpips is None:
        report["lpips_note"] = LPIPS_MISSING
    return report


def texturing_diversity(
    run: Run, dataset: Dataset, names: list[str], config: EvalConfig, lpips=None, progress: bool = True
) -> dict[str, Any]:
    """Mean pairwise 1 - SSIM of config.diversity_k textures sampled for each shape's own boxes and geometry,
    rendered at `config.diversity_render_size`, and with an LPIPS model (`tmnet_jax.models.lpips.load_lpips`)
    their mean pairwise LPIPS (Table 4's measure)."""
    textures, k, seed = run.textures, config.diversity_k, config.seed
    views, size = config.views, config.diversity_render_size
    latents = run_latents(textures, run.workdir)
    values, perceptual = [], []
    bar = Progress(len(names), label="diversity", enabled=progress)
    for name in names:
        g = dataset.geometry(name)
        vectors = shape_vectors(textures, dataset, latents, name)
        renders = []
        for j in range(k):
            key = jax.random.fold_in(jax.random.key(seed), j)
            drawn = textures.sample_shape(vectors, key, config.sampling.temperature)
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
        "protocol": {"views": views, "size": size, "normalisation": "each texture's own unit cube"},
        "one_minus_ssim": float(np.mean(values)),
        "per_shape": dict(zip(names, values)),
        "lpips": float(np.mean(perceptual)) if perceptual else None,
    }
    if lpips is None:
        report["lpips_note"] = LPIPS_MISSING
    else:
        report["lpips_per_shape"] = dict(zip(names, perceptual))
    return report


def prepared_parts(dataset: Dataset, name: str) -> tuple[np.ndarray, np.ndarray]:
    """A prepared shape's (patches (P, 6, l, l, C) in [-1, 1], part indices (P,)) of its existing parts."""
    return training_patches(dataset, name), np.flatnonzero(dataset.geometry(name)["exists"])


def seed_sampler(run: Run, dataset: Dataset, options: SamplingOptions):
    """(name, keys) -> the seed-part patches (len(keys), 6, l, l, C) in [-1, 1] sampled (unguided) for a
    prepared shape's own geometry, one per key (only the seed part's priors run)."""
    textures = run.textures
    latents = run_latents(textures, run.workdir)
    seed = textures.plan.seed

    def sample(name: str, keys: list) -> np.ndarray:
        vector = shape_vectors(textures, dataset, latents, name)[seed]
        drawn = textures.sample_shapes([{seed: vector}] * len(keys), keys, options.temperature)
        return np.stack([d[seed]["patches"] for d in drawn])

    return sample


GENERATION_BATCH = 8  # shapes drawn together (the results do not depend on it)


def generate_textured(run: Run, config: EvalConfig, progress: bool = True) -> list[TexturedShape]:
    """Textured shapes 0 .. config.generated - 1 of config.seed under config.sampling (`inference.Run.generate`;
    every decoded shape holds the run's seed part)."""
    count, seed = config.generated, config.seed
    bar = Progress(count, label="generate", enabled=progress)
    shapes = []
    for start in range(0, count, GENERATION_BATCH):
        batch = run.generate_batch(list(range(start, min(count, start + GENERATION_BATCH))), seed, config.sampling)
        shapes += batch
        bar.update(len(batch))
    bar.close()
    return shapes


def generation(
    shapes: list[TexturedShape],
    run: Run,
    dataset: Dataset,
    config: EvalConfig,
    reference_of,
    source: str,
    inception=None,
    progress: bool = True,
) -> dict[str, Any]:
    """Table 3, novelty, part consistency and holes of generated textured shapes (`generate_textured`):
    {"fid", "kid", "novelty", "part_consistency", "holes"}; reference_of, source: `reference_shapes`."""
    textures, seed, fid_reference = run.textures, config.seed, config.fid_reference
    protocol = RenderProtocol(config.views, config.size)
    count = len(shapes)
    train = dataset.split("train")
    if fid_reference is not None and fid_reference < len(train):
        train = sorted(np.random.default_rng(seed).choice(train, fid_reference, replace=False).tolist())
    fid_protocol = protocol.record(generated=count, reference_shapes=len(train), reference=source)
    fid_protocol["normalisation"] = "each shape's own unit cube"
    scores = fid_kid(
        [list(s.parts.values()) for s in shapes], [reference_of(n) for n in train], protocol, inception, progress
    )
    vaes = textures.texture_vaes
    feats = {
        "generated": texture_vae_features(
            vaes, [(np.stack([t["patches"] for t in s.textures.values()]), np.array(list(s.textures))) for s in shapes]
        ),
        "training": texture_vae_features(vaes, [prepared_parts(dataset, n) for n in train]),
    }
    own = texture_vae_distances(feats["generated"], feats["training"])
    fid = {"value": None if scores is None else scores["fid"], "protocol": fid_protocol, "texture_vae_fd": own["fd"]}
    kid = {"value": None, "protocol": fid_protocol, "texture_vae_kid": own["kid"]}
    if held_out := dataset.split("test"):
        feats["held_out"] = texture_vae_features(vaes, [prepared_parts(dataset, n) for n in held_out])
        kid["texture_vae_kid_held_out"] = {
            f"{side}_vs_held_out": distances(feats[side], feats["held_out"])["kid"]
            for side in ("generated", "training")
        } | {"held_out_parts": len(feats["held_out"])}
    if scores is None:
        fid["reason"] = kid["reason"] = FID_MISSING
    else:
        kid |= {"value": scores["kid"]["kid"]} | {k: v for k, v in scores["kid"].items() if k != "kid"}
        fid["images"] = kid["images"] = scores["images"]
    fid["texture_vae_note"] = kid["texture_vae_note"] = NOT_COMPARABLE
    training = {n: training_boxes(dataset, n) for n in dataset.split("train")}
    novel = {
        "chamfer": novelty([s.geometry for s in shapes], dataset, progress=progress),
        "ssim": novelty_ssim(
            {s.name: list(s.parts.values()) for s in shapes}, training, min(protocol.size, 128), progress
        ),
    }
    seed = textures.plan.seed
    generated_colour = [seed_coherence({p: t["patches"] for p, t in s.textures.items()}, seed) for s in shapes]
    consistency = part_consistency(
        [c for c in generated_colour if c is not None], data_coherence(dataset, held_out or train, seed)
    )
    holes = generated_holes([{p: t["patches"] for p, t in s.textures.items()} for s in shapes], dataset, seed)
    return {"fid": fid, "kid": kid, "novelty": novel, "part_consistency": consistency, "holes": holes}


def part_consistency(generated: list[float], data: list[float]) -> dict[str, Any]:
    """Fig 21's seed colour distance (`seed_coherence`) of generated shapes against held-out data shapes':
    {"generated": stats, "data": stats, "median_ratio": generated median / data median}."""
    a, b = describe(generated), describe(data)
    ratio = a["median"] / b["median"] if generated and data and b["median"] > 0 else None
    return {
        "generated": a,
        "data": b,
        "median_ratio": ratio,
        "protocol": "per shape, the mean over its other parts of the RGB distance between their mean opaque colour "
        "and the seed part's (in [0, 1]); data: the held-out shapes (the training ones without a test split)",
    }


def evaluate_run(
    workdir: str | Path,
    dataset: Dataset,
    config: EvalConfig = EvalConfig(),
    json_path: str | Path | None = None,
    *,
    vgg16: str | Path | None = None,
    lpips: str | Path | None = None,
    fid_weights: str | Path | None = None,
    reference: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every metric of the module docstring on the data set's test split under `config`; written to json_path
    when given. vgg16: the run's VGG16 weights (image-guided runs encoded with them); lpips, fid_weights: local
    weight files (`tmnet_jax.models.lpips`, `tmnet_jax.models.fid_inception`); reference: the raw folder of
    ground-truth shapes (default: the one the manifest records)."""
    t0 = time.perf_counter()
    if not dataset.split("train") or not dataset.split("test"):
        raise TmnetError(
            f"{dataset.root}: {len(dataset.split('train'))} training / {len(dataset.split('test'))} test shapes; the "
            "evaluation needs both (generated shapes are compared with the training ones, the rest with the test ones)"
        )
    # weights and the reference folder first: a bad file is an error before minutes of evaluation
    lpips_model = load_lpips(lpips) if lpips is not None else None
    inception = load_fid_inception(fid_weights) if fid_weights is not None else None
    reference_of, source = reference_shapes(dataset, reference)
    run = load_run(workdir, vgg16=vgg16)
    textures = run.require_textures()
    protocol = RenderProtocol(config.views, config.size)
    test = dataset.split("test")[: config.max_shapes or None]
    report: dict[str, Any] = {"workdir": str(workdir), "data": str(dataset.root), "split": "test"}
    report |= {"views": config.views, "settings": config.record()}
    report["autoencoding"] = autoencoding(run, dataset, test, protocol, reference, lpips_model, progress)
    report["texture"] = evaluate_texture_vae(textures.texture_vaes, dataset, "test")
    report["priors"] = prior_nll(run, dataset)
    report["diversity"] = texturing_diversity(
        run, dataset, test[: config.diversity_shapes], config, lpips_model, progress
    )
    if textures.image_guided:
        guided = test[: config.guided_shapes]
        report["image_guided"] = evaluate_image_guided(run, dataset, guided, config, reference, progress)
    shapes = generate_textured(run, config, progress)
    report |= generation(shapes, run, dataset, config, reference_of, source, inception, progress)
    sampler = seed_sampler(run, dataset, config.sampling)
    report["holes"]["textured"] = textured_holes(
        sampler, dataset, test, textures.plan.seed, config.holes_k, config.seed, progress
    )
    report["seconds"] = time.perf_counter() - t0
    if json_path is not None:
        atomic_write_json(json_path, report)
    return report


def prior_nll(run: Run, dataset: Dataset) -> dict[str, Any]:
    """Held-out NLL of every trained prior (`evaluate_prior`), keyed "<level>_<key>"; an exported run, which has no
    encoded maps, gives its stages' own recorded numbers instead."""
    textures, layout, priors = run.textures, RunLayout(run.workdir), {}
    for level, part in (k for k in textures.plan.order() if k in textures.priors):  # per-part priors may be missing
        if layout.export_path.exists():
            recorded = layout.read_eval(prior_stage(level, part))
            priors[f"{level}_{part}"] = None if recorded is None else recorded | {"from": "the run's eval.json"}
            continue
        model, prior_config, _ = load_prior(run.workdir, level, part)
        _, train, held_out = prior_sources(run.workdir, dataset, level, part, config=prior_config)
        priors[f"{level}_{part}"] = evaluate_prior(model, train, held_out) if held_out is not None else None
    return priors


def report_line(r: dict) -> str:
    """One line summing up a `tmnet eval` report."""
    fmt = lambda v, spec=".3f": "n/a" if v is None else format(v, spec)  # noqa: E731
    a, d = r["autoencoding"], r["diversity"]
    nll = ", ".join(
        f"{k} {v['nll_bits_per_token']:.2f} (unigram {v['unigram_bits_per_token']:.2f})"
        for k, v in r["priors"].items()
        if v
    )
    return (
        f"autoencoding over {a['shapes']} test shapes: SSIM alpha {fmt(a['ssim_alpha'])}, colour "
        f"{fmt(a['ssim_color'])}, LPIPS {fmt(a['lpips'])}; texture PSNR {r['texture']['psnr']:.2f} dB; prior NLL "
        f"bits/token: {nll}; FID {fmt(r['fid']['value'], '.1f')}, KID {fmt(r['kid']['value'], '.4f')} (TextureVAE "
        f"features: FD {r['fid']['texture_vae_fd']:.2f}, KID {r['kid']['texture_vae_kid']['kid']:.4f}); diversity "
        f"LPIPS {fmt(d['lpips'])}, 1 - SSIM {d['one_minus_ssim']:.3f}; novelty: median nearest-training Chamfer "
        f"{r['novelty']['chamfer']['nearest_training']['median']:.4f}, SSIM "
        f"{r['novelty']['ssim']['nearest_ssim']['median']:.3f}; "
        + holes_line(r)
        + f" ({r['seconds']:.0f} s)"
        + guided_line(r)
    )


def holes_line(r: dict) -> str:
    """The holes and part-consistency part of `report_line`."""
    h, c = r["holes"], r["part_consistency"]
    fmt = lambda v, spec: "n/a" if v is None else format(v, spec)  # noqa: E731
    return (
        f"holey {h['part']}s: {h['generated']['holey_fraction']:.0%} generated vs "
        f"{h['training']['holey_fraction']:.0%} training (TVD {h['total_variation']:.2f}, chance floor "
        f"{h['total_variation_floor']['median']:.2f}), kept by "
        f"{fmt(h['textured']['keep_fraction'], '.0%')} of re-texturings; seed colour distance "
        f"{fmt(c['median_ratio'], '.2f')}x the data's"
    )


def guided_line(r: dict) -> str:
    """The image-guided part of `report_line` ("" for runs without image-guided priors)."""
    if "image_guided" not in r:
        return ""
    g, u, c = r["image_guided"]["guided"], r["image_guided"]["unguided"], r["image_guided"]["camera"]
    return (
        f"; image-guided over {r['image_guided']['shapes']} shapes: masked SSIM {g['masked_ssim']:.3f} guided vs "
        f"{u['masked_ssim']:.3f} unguided, Lab EMD {g['histogram_emd']:.2f} vs {u['histogram_emd']:.2f}; camera "
        f"estimate IoU {c['estimated_iou']:.3f} (known {c['known_iou']:.3f}), {c['angle_error_deg']:.1f} deg off; "
        f"dominant colour nearer the guide's in {r['image_guided']['dominant_colour']['guided_nearer']:.0%} of pairs"
    )
