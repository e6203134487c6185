"""Generated textured shapes against the training set: Table 3 (FID and KID of renders) and the
novelty of Fig 11 by multi-view SSIM.

- FID / KID: every generated shape and every reference (training) shape is rendered from
  the protocol's views, each under its own unit-cube normalisation; each render is one
  image. With the FID Inception (`tmnet_jax.models.fid_inception`) its 2048-d pool
  features give FID (`frechet_distance`) and KID (`kernel_inception_distance`), the
  paper's Table 3 measure. Without it, the same two distances are computed on the run's
  own TextureVAE features of the parts' atlases (pooled z_e, `seed_features`): useful to
  compare runs of this project, not comparable with any published number.
- Novelty by SSIM: each generated shape's nearest training shape (textured boxes) by the
  mean SSIM of 6 views.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from flax import nnx

from tmnet_jax.data.augment import different_shapes
from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.references import textured_boxes
from tmnet_jax.eval.geometry import describe
from tmnet_jax.eval.render_compare import RenderProtocol
from tmnet_jax.geometry.box import atlas_to_patches, texels_to_unit
from tmnet_jax.geometry.distributions import frechet_distance, kernel_inception_distance
from tmnet_jax.geometry.metrics import render_ssim
from tmnet_jax.geometry.render import render_views, unit_cube_normalization
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.progress import Progress

NOVELTY_VIEWS = 6
SPREAD_SHAPES = 64  # training shapes compared with each other for the SSIM spread (quadratic cost)
NOT_COMPARABLE = (
    "on this run's TextureVAE features of the part atlases: compares runs of this project, "
    "not comparable with the paper's FID"
)


def training_boxes(dataset: Dataset, name: str) -> list[TexturedMesh]:
    """A prepared shape's textured boxes (registered box + baked atlas per existing part), in part order."""
    return list(textured_boxes(dataset, name).values())


def training_patches(dataset: Dataset, name: str) -> np.ndarray:
    """A prepared shape's part patches (P, 6, l, l, C) in [-1, 1], one row per existing part."""
    g = dataset.geometry(name)
    parts = dataset.parts
    return texels_to_unit(
        np.stack([atlas_to_patches(dataset.atlas(name, parts[p])) for p in np.flatnonzero(g["exists"])])
    )


def render_shape(meshes: list[TexturedMesh], protocol: RenderProtocol) -> list[np.ndarray]:
    """A shape's renders (views of (size, size, 3) uint8) under its own unit-cube normalisation."""
    norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
    return render_views(meshes, views=protocol.views, size=protocol.size, normalization=norm)


@nnx.jit
def _inception(model: nnx.Module, images):
    return model(images)


def inception_features(model: nnx.Module, images: Sequence[np.ndarray], batch: int = 16) -> np.ndarray:
    """(N, 2048) pool features of the FID Inception for N (H, W, 3) uint8 images, `batch` at a time
    (one compiled function for every call; the last batch is padded)."""
    out = []
    for start in range(0, len(images), batch):
        chunk = np.stack(images[start : start + batch]).astype(np.float32) / 255.0
        padded = np.concatenate([chunk, np.repeat(chunk[-1:], batch - len(chunk), 0)]) if len(chunk) < batch else chunk
        out.append(np.asarray(_inception(model, padded))[: len(chunk)])
    return np.concatenate(out)


def distances(generated: np.ndarray, reference: np.ndarray, seed: int = 0) -> dict[str, Any]:
    """{"fd", "kid" (with "std", "stderr", "subsets", "subset_size")} of two feature sets (N, D), (M, D)."""
    kid = kernel_inception_distance(generated, reference, subsets=100, subset_size=1000, seed=seed)
    return {"fd": frechet_distance(generated, reference), "kid": kid}


def fid_kid(
    generated: list[list[TexturedMesh]],
    reference: list[list[TexturedMesh]],
    protocol: RenderProtocol,
    inception: nnx.Module | None,
    progress: bool = True,
) -> dict[str, Any] | None:
    """FID and KID of the renders of generated shapes against those of the reference shapes, or None without
    an Inception. Returns {"fid", "kid": {...}, "images": {"generated", "reference"}}."""
    if inception is None:
        return None
    bar = Progress(len(generated) + len(reference), label="FID renders", enabled=progress)
    features = []
    for shapes in (generated, reference):
        rows = []  # features shape by shape: the renders of thousands of shapes would not fit in memory
        for meshes in shapes:
            rows.append(inception_features(inception, render_shape(meshes, protocol)))
            bar.update(1)
        features.append(np.concatenate(rows))
    bar.close()
    d = distances(*features)
    return {"fid": d["fd"], "kid": d["kid"], "images": {"generated": len(features[0]), "reference": len(features[1])}}


def texture_vae_features(vaes: TextureVAEs, shapes: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The TextureVAE features (pooled z_e, each part's by its model) (N, D) of every part of shapes: a list per
    shape of (patches (P, 6, l, l, C) in [-1, 1], part indices (P,))."""
    return vaes.features(np.concatenate([x for x, _ in shapes]), np.concatenate([ids for _, ids in shapes]))


def texture_vae_distances(generated: np.ndarray, reference: np.ndarray) -> dict[str, Any]:
    """FD and KID between two sets of `texture_vae_features`: {"fd", "kid", "parts": {"generated", "reference"},
    "note"}."""
    d = distances(generated, reference)
    return d | {"parts": {"generated": len(generated), "reference": len(reference)}, "note": NOT_COMPARABLE}


def novelty_ssim(
    generated: dict[str, list[TexturedMesh]],
    training: dict[str, list[TexturedMesh]],
    size: int = 128,
    progress: bool = True,
) -> dict[str, Any]:
    """Each generated shape's nearest training shape by the mean SSIM of 6 views (each shape under its own
    normalisation): {"views", "size", "nearest_ssim": stats, "training_to_training": stats of each training
    shape's nearest other training shape, not its augmented copy (among the first SPREAD_SHAPES),
    "per_sample": [{"sample", "nearest", "ssim"}]}. A copy of a training shape scores 1."""
    protocol = RenderProtocol(views=NOVELTY_VIEWS, size=size)
    bar = Progress(len(generated) + len(training), label="novelty SSIM", enabled=progress)
    rendered = {}
    for name, meshes in training.items():
        rendered[name] = render_shape(meshes, protocol)
        bar.update(1)
    rows = []
    for name, meshes in generated.items():
        views = render_shape(meshes, protocol)
        scores = {t: float(np.mean([render_ssim(a, b) for a, b in zip(views, r)])) for t, r in rendered.items()}
        best = max(scores, key=scores.get)
        rows.append({"sample": name, "nearest": best, "ssim": scores[best]})
        bar.update(1)
    bar.close()
    mean_ssim = lambda a, b: float(np.mean([render_ssim(x, y) for x, y in zip(a, b)]))  # noqa: E731
    names = list(rendered)[:SPREAD_SHAPES]
    spread = (
        [
            max((mean_ssim(rendered[a], rendered[b]) for b in names if different_shapes(a, b)), default=float("nan"))
            for a in names
        ]
        if len(names) > 1
        else []
    )
    return {
        "views": NOVELTY_VIEWS,
        "size": size,
        "nearest_ssim": describe([r["ssim"] for r in rows]),
        "training_to_training": describe(spread),
        "per_sample": rows,
    }


def mean_opaque_rgb(patches: np.ndarray) -> np.ndarray | None:
    """(3,) mean RGB in [0, 1] of the opaque texels (alpha above one half) of patches (6, l, l, C) in [-1, 1];
    None when none is opaque."""
    texels = (np.asarray(patches, np.float64) + 1.0) / 2.0
    opaque = texels[..., 3] > 0.5 if texels.shape[-1] == 4 else np.ones(texels.shape[:-1], bool)
    return texels[..., :3][opaque].mean(0) if opaque.any() else None


def data_coherence(dataset: Dataset, names: list[str], seed: int) -> list[float]:
    """`seed_coherence` of prepared shapes (those with the seed part and another opaque part)."""
    out = []
    for name in names:
        g = dataset.geometry(name)
        parts = {
            int(p): texels_to_unit(atlas_to_patches(dataset.atlas(name, dataset.parts[p])))
            for p in np.flatnonzero(g["exists"])
        }
        if (c := seed_coherence(parts, seed)) is not None:
            out.append(c)
    return out


def seed_coherence(textures: dict[int, np.ndarray], seed: int) -> float | None:
    """How far a shape's other parts' colours lie from its seed part's: the mean over the non-seed parts of the
    Euclidean distance between mean opaque RGB values (in [0, 1]); textures: part index -> patches
    (6, l, l, C) in [-1, 1]. None without the seed part or another opaque part."""
    if seed not in textures or (anchor := mean_opaque_rgb(textures[seed])) is None:
        return None
    others = [mean_opaque_rgb(p) for part, p in textures.items() if part != seed]
    distances = [float(np.linalg.norm(rgb - anchor)) for rgb in others if rgb is not None]
    return float(np.mean(distances)) if distances else None
