"""The held-out evaluation of each training stage (what RUN/<stage>/eval.json holds).

- `evaluate_part_vaes`: PartVAE reconstruction of held-out parts (vertex error);
- `evaluate_sp_vae`: SP-VAE reconstruction of held-out structure codes;
- `evaluate_texture_vae`: TextureVAE reconstruction quality (PSNR, alpha, holes, perplexity, seams);
- `evaluate_prior`: a prior's held-out NLL in bits per token against a unigram baseline.

Only inference code: restored models and the data set, no training code.
"""

from __future__ import annotations

import math
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.loaders import StructureSource, TexturePatchSource
from tmnet_jax.geometry.acap import reconstruct_vertices
from tmnet_jax.geometry.box import seam_consistency, template_box
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.models.image_prior import ImagePrior, prior_nll
from tmnet_jax.models.part_vaes import PartVAEs
from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.models.sp_vae import SPVAE, decode_shapes, encode_shapes
from tmnet_jax.models.texture_vae import TextureVAE, perplexity
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.runs.config import ConfigError


def evaluate_part_vaes(vaes: PartVAEs, dataset: Dataset, split: str = "test") -> dict[str, Any]:
    """Held-out reconstruction of every present part of `split` through its group's PartVAE (posterior mean).

    vertex_error: mean distance between decoded and registered vertices, as a fraction of the part's
    bounding-box diagonal, with the decoded part placed at the registered part's vertex mean;
    roundtrip_error: the same for the registered features without the network (the floor set by
    features -> vertices); feature_mse: per normalised feature. Per group and over all parts.
    """
    box = template_box(vaes.category)
    rows: dict[str, list[tuple[float, float, float]]] = {}
    for shape in dataset.split(split):
        g = dataset.geometry(shape)
        exists = g["exists"].astype(bool)
        features = dataset.normalizer.normalize(g["features"]).astype(np.float32)
        decoded = vaes.decode(vaes.encode(features, exists), exists)
        for part in np.flatnonzero(exists):
            group = vaes.part_group.get(int(part))
            if group is None:
                continue
            truth = g["vertices"][part].astype(np.float64)
            center = truth.mean(0)
            diag = float(np.linalg.norm(truth.max(0) - truth.min(0)))
            rebuilt = reconstruct_vertices(vaes.normalizer.denormalize(decoded[part]), center=center, box=box)
            floor = reconstruct_vertices(g["features"][part], center=center, box=box)
            rows.setdefault(group, []).append(
                (
                    float(np.linalg.norm(rebuilt - truth, axis=1).mean()) / diag,
                    float(np.linalg.norm(floor - truth, axis=1).mean()) / diag,
                    float(np.mean((decoded[part] - features[part]) ** 2)),
                )
            )
    if not rows:
        raise ConfigError(f"{dataset.root}: split {split!r} has no parts the PartVAEs model")

    def summary(values):
        a = np.asarray(values)
        return {
            "parts": len(a),
            "vertex_error": float(a[:, 0].mean()),
            "vertex_error_max": float(a[:, 0].max()),
            "roundtrip_error": float(a[:, 1].mean()),
            "feature_mse": float(a[:, 2].mean()),
        }

    return {
        "split": split,
        **summary([r for v in rows.values() for r in v]),
        "groups": {g: summary(v) for g, v in rows.items()},
    }


def evaluate_sp_vae(model: SPVAE, source: StructureSource) -> dict[str, Any]:
    """Code-level reconstruction of held-out shapes through the posterior mean.

    exists_accuracy: over all parts; relation_accuracy: supports / supported-by / symmetric
    flags of existing parts (thresholded at 0.5); center_error: mean distance between decoded and
    true centers of existing parts (world units); latent_rmse: of existing parts, in PartVAE latent units.
    """
    if len(source) == 0:
        raise ConfigError("no shapes to evaluate")
    items = [source[i] for i in range(len(source))]
    latents = np.stack([x["latents"] for x in items])
    structure = np.stack([x["structure"] for x in items])
    code = decode_shapes(model, encode_shapes(model, latents, structure))
    layout = StructureLayout(structure.shape[1])
    exists = structure[..., 0] > 0.5
    flags = np.zeros(layout.size, bool)
    flags[layout.supports] = flags[layout.supported_by] = True
    flags[layout.symmetric] = True
    relation_ok = (code.structure[..., flags] > 0.5) == (structure[..., flags] > 0.5)
    center_err = np.linalg.norm(code.structure[..., layout.center] - structure[..., layout.center], axis=-1)
    return {
        "shapes": len(items),
        "exists_accuracy": float(((code.exists > 0.5) == exists).mean()),
        "relation_accuracy": float(relation_ok[exists].mean()),
        "center_error": float(center_err[exists].mean()),
        "latent_rmse": float(np.sqrt(((code.latents - latents) ** 2)[exists].mean())),
    }


def evaluate_texture_vae(
    vaes: TextureVAEs | TextureVAE, dataset: Dataset, split: str = "test", batch_size: int = 8
) -> dict[str, Any]:
    """Held-out reconstruction quality of the parts of `split`, each part through the run's model for it
    (`TextureVAEs`; a bare TextureVAE serves every part).

    psnr: dB over RGB of texels whose input alpha is 1 (values in [0, 1], pooled MSE);
    alpha_accuracy: fraction of texels whose decoded alpha (thresholded at 0.5) matches;
    hole_recall: fraction of the input's transparent texels decoded transparent (None
    when the split has none); hole_precision: fraction of the decoded transparent
    texels that are transparent in the input (None when none is decoded);
    perplexity_top / _bottom (and _middle for atlases): effective codes used over the split (with one model
    per part, the mean over the models of each one's), also as fractions of the codebook; seam / seam_input:
    mean seam consistency of decoded / input atlases (mean |RGBA difference| in [0, 1] over the 12 seam pairs).
    """
    if isinstance(vaes, TextureVAE):
        vaes = TextureVAEs.shared(vaes, dataset.parts)
    source = TexturePatchSource(dataset, split)
    if len(source) == 0:
        raise ConfigError(f"{dataset.root}: split {split!r} has no parts to evaluate")
    k = vaes.config.n_codes
    sq_err, opaque, alpha_ok, texels = 0.0, 0, 0, 0
    holes, decoded_holes, holes_kept = 0, 0, 0
    counts: dict[str, np.ndarray] = {}
    seams, seams_in = [], []
    for start in range(0, len(source), batch_size):
        items = [source[i] for i in range(start, min(start + batch_size, len(source)))]
        patches, part_ids = np.stack([x["patches"] for x in items]), [int(x["part"]) for x in items]
        recon, maps = vaes.reconstruct(patches, part_ids)
        opaque_everywhere = np.ones(patches.shape[:-1], bool)  # RGB patches have no holes
        target_alpha = patches[..., 3] > 0 if patches.shape[-1] == 4 else opaque_everywhere
        decoded_alpha = recon[..., 3] > 0 if recon.shape[-1] == 4 else opaque_everywhere
        rgb_err = ((recon[..., :3] - patches[..., :3]) / 2.0) ** 2
        sq_err += float(rgb_err[target_alpha].sum())
        opaque += int(target_alpha.sum()) * 3
        alpha_ok += int((target_alpha == decoded_alpha).sum())
        texels += target_alpha.size
        holes += int((~target_alpha).sum())
        decoded_holes += int((~decoded_alpha).sum())
        holes_kept += int((~target_alpha & ~decoded_alpha).sum())
        for key, rows in vaes.groups(part_ids):
            c = counts.setdefault(key, np.zeros((len(maps), k)))
            for level, m in enumerate(maps):
                c[level] += np.bincount(m[rows].ravel(), minlength=k)
        for decoded, original in zip(recon, patches):
            seams.append(seam_consistency((decoded + 1.0) / 2.0))
            seams_in.append(seam_consistency((original + 1.0) / 2.0))
    mse = sq_err / max(opaque, 1)
    levels = {
        name: float(np.mean([float(perplexity(jnp.asarray(c[i]))) for c in counts.values()]))
        for i, name in enumerate(vaes.config.levels)
    }
    return {
        "split": split,
        "parts": len(source),
        "models": len(counts),
        "psnr": float(10 * np.log10(1.0 / max(mse, 1e-12))),
        "alpha_accuracy": alpha_ok / max(texels, 1),
        "hole_recall": holes_kept / holes if holes else None,
        "hole_precision": holes_kept / decoded_holes if decoded_holes else None,
        **{f"perplexity_{name}": v for name, v in levels.items()},
        **{f"perplexity_{name}_fraction": v / k for name, v in levels.items()},
        "seam": float(np.mean(seams)),
        "seam_input": float(np.mean(seams_in)),
    }


@partial(jax.jit, static_argnums=0)
def _batch_nll(graphdef, state, batch):
    """Per-example NLL sums (B,) in nats."""
    return prior_nll(nnx.merge(graphdef, state), batch, deterministic=True).sum(axis=(1, 2))


def unigram_bits(train, test, n_codes: int) -> float:
    """Bits per test token under the training maps' code frequencies (add-one smoothed)."""
    counts = np.ones(n_codes)
    for i in range(len(train)):
        counts += np.bincount(train[i]["codes"].ravel(), minlength=n_codes)
    logp = np.log2(counts / counts.sum())
    total, tokens = 0.0, 0
    for i in range(len(test)):
        codes = test[i]["codes"].ravel()
        total -= float(logp[codes].sum())
        tokens += codes.size
    return total / max(tokens, 1)


def evaluate_prior(model: PixelSNAIL | ImagePrior, train, test, batch_size: int = 8) -> dict[str, Any]:
    """Held-out NLL in bits per token, the unigram baseline and the relative reduction. An image-guided prior's
    test examples include its unguided ones (zero crops); its report adds the NLL of the guided and of the
    unguided examples apart ("nll_guided_bits_per_token", "nll_unguided_bits_per_token")."""
    graphdef, state = nnx.split(model)
    sums = []
    for start in range(0, len(test), batch_size):
        items = [test[i] for i in range(start, min(start + batch_size, len(test)))]
        batch = {k: jnp.asarray(np.stack([x[k] for x in items])) for k in items[0]}
        sums += np.asarray(_batch_nll(graphdef, state, batch), np.float64).tolist()
    per_example = int(np.prod(test[0]["codes"].shape)) if len(test) else 0
    tokens = per_example * len(sums)
    nll = sum(sums) / max(tokens, 1) / math.log(2.0)
    baseline = unigram_bits(train, test, model.config.n_codes)
    report = {
        "examples": len(test),
        "tokens": tokens,
        "nll_bits_per_token": nll,
        "unigram_bits_per_token": baseline,
        "reduction_vs_unigram": 1.0 - nll / baseline,
    }
    if hasattr(test, "is_blank"):
        for name, want in (("guided", False), ("unguided", True)):
            picked = [v for i, v in enumerate(sums) if test.is_blank(i) == want]
            report[f"nll_{name}_bits_per_token"] = sum(picked) / max(len(picked) * per_example, 1) / math.log(2.0)
    return report
