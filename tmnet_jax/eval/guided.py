"""The evaluation of image-guided texturing (paper Fig. 16; `tmnet eval` on a run with image-guided priors).

For each held-out shape: its ground truth (`tmnet_jax.data.references.reference_parts`) is rendered from one
random camera near the evaluation views (the image-condition settings, a stream of its own per shape and
seed), with the part masks from the same rays: the guide. The shape is textured k times guided (every part
conditioned on its crop of the guide) and k times unguided (zero crops), on its own boxes with the same keys;
every result is rendered from the guide's camera under the ground truth's unit cube, and compared with the
guide inside the guide's foreground: `masked_ssim` (higher is closer), `lab_histogram_emd` (Lab units,
lower is closer) and the Lab distance between the two dominant colours (`dominant_lab`); `dominant_colour`
counts how often the guided result's dominant colour is nearer the guide's than the unguided result's with
the same key is. The camera estimate is measured on the same guides: the shape's silhouette fitted to the
guide's foreground (`estimate_camera`) against the known camera (IoU and the angle between the two views).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.image_condition import guide_cameras, part_crops, render_guides
from tmnet_jax.data.references import reference_parts
from tmnet_jax.eval.config import EvalConfig
from tmnet_jax.geometry.cameras import estimate_camera, silhouette_iou, view_angle_error
from tmnet_jax.geometry.image_metrics import dominant_lab, lab_histogram_emd, masked_ssim
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import Camera, Scene, contact_sheet
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.inference.run import Run
from tmnet_jax.progress import Progress
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.sampling.options import SamplingOptions
from tmnet_jax.sampling.textures import TextureModel, geometry_vectors, textured_parts

EVAL_STREAM = 7919  # offsets the guide cameras' stream from the training renders' (same shape names)


def guide_camera(textures: TextureModel, name: str, seed: int) -> Camera:
    """The evaluation guide camera of shape `name` (the run's image-condition camera distribution)."""
    return guide_cameras(textures.config.image_condition, name, 1, EVAL_STREAM + seed)[0]


def render_guide(textures: TextureModel, parts: dict[int, TexturedMesh], camera: Camera):
    """(image (S, S, 3) uint8, part ids (S, S) int16, crops (n, crop, crop, 4)) of parts from camera."""
    image = textures.config.image_condition
    images, ids = render_guides(parts, [camera], image.size)
    return images[0], ids[0], part_crops(images[0], ids[0], len(textures.plan.parts), image.crop)


def run_latents(textures: TextureModel, workdir) -> dict[str, np.ndarray] | None:
    """RUN's PartVAE latents per shape when the run's priors take them as geometry, else None (read once)."""
    if textures.config.prior_geometry in ("part_latent", "latent"):
        return RunLayout(workdir).read_part_latents()
    return None


def shape_vectors(
    textures: TextureModel, dataset: Dataset, latents: dict[str, np.ndarray] | None, name: str
) -> dict[int, np.ndarray]:
    """A prepared shape's geometry vectors for the run's priors. latents: `run_latents`."""
    g = dataset.geometry(name)
    kind = textures.config.prior_geometry
    latents = latents[name] if kind in ("part_latent", "latent") else None
    features = dataset.normalizer.normalize(g["features"]).astype(np.float32)
    return geometry_vectors(kind, g["exists"].astype(bool), latents, features, g["structure"])


METRICS = ("masked_ssim", "histogram_emd", "dominant_distance")


def score(guide: np.ndarray, foreground: np.ndarray, view: np.ndarray) -> dict[str, float]:
    """masked SSIM, Lab histogram EMD and the Lab distance of the dominant colours of a render against the guide,
    over the guide's foreground."""
    dominant = np.linalg.norm(dominant_lab(view, foreground) - dominant_lab(guide, foreground))
    return {
        "masked_ssim": masked_ssim(guide, view, foreground),
        "histogram_emd": lab_histogram_emd(guide, foreground, view, foreground),
        "dominant_distance": float(dominant),
    }


def texture_against_guide(
    textures: TextureModel,
    dataset: Dataset,
    latents: dict[str, np.ndarray] | None,
    name: str,
    guide: tuple[np.ndarray, np.ndarray, np.ndarray],
    camera: Camera,
    normalization,
    k: int,
    seed: int,
    options: SamplingOptions = SamplingOptions(),
) -> dict[str, list]:
    """k guided and k unguided textures of prepared shape `name`, each rendered from `camera` (frame:
    `normalization`) and scored against the guide (image, part ids, crops); latents: `run_latents`; options: the
    temperature of both and the guided samples' classifier-free guidance strength: {"guided": [...], "unguided": [...],
    "renders": {"guided": [...], "unguided": [...]}}."""
    image, ids, crops = guide
    foreground = ids >= 0
    vectors = shape_vectors(textures, dataset, latents, name)
    vertices = dataset.geometry(name)["vertices"]
    out: dict[str, Any] = {"guided": [], "unguided": [], "renders": {"guided": [], "unguided": []}}
    for mode, inputs in (("guided", textures.image_inputs(crops)), ("unguided", None)):
        for j in range(k):
            key = jax.random.fold_in(jax.random.key(seed), j)
            guidance = options.guidance if inputs is not None else 0.0
            drawn = textures.sample_shape(vectors, key, options.temperature, images=inputs, guidance=guidance)
            meshes = list(textured_parts(vertices, drawn, dataset.category, dataset.l).values())
            view = Scene(meshes, normalization).render(camera, image.shape[:2])
            out[mode].append(score(image, foreground, view))
            out["renders"][mode].append(view)
    return out


def _mean(rows: list[dict[str, float]]) -> dict[str, float]:
    return {m: float(np.mean([r[m] for r in rows])) for m in METRICS}


def evaluate_image_guided(
    run: Run,
    dataset: Dataset,
    names: list[str],
    config: EvalConfig = EvalConfig(),
    reference=None,
    progress: bool = True,
    sheet: Path | None = None,
    sheet_shapes: int = 4,
) -> dict[str, Any]:
    """The module docstring's report over the held-out shapes `names`: {"guided": {masked_ssim, histogram_emd},
    "unguided": {...}, "shapes", "samples", "guidance", "relative": guided vs unguided, "camera": {known_iou,
    estimated_iou, angle_error_deg (means), "seconds"}, "per_shape", "protocol"}. sheet: a PNG of the first
    sheet_shapes shapes, a row each: the guide, the k guided results, the k unguided ones (all in the guide's
    view). config: k = config.guided_k samples per shape, config.seed, config.sampling (its guidance: the guided
    samples' classifier-free guidance strength, 0: plain conditional sampling)."""
    textures, k, seed = run.require_textures(), config.guided_k, config.seed
    reference_of, source = reference_parts(dataset, reference)
    latents = run_latents(textures, run.workdir)
    rows, guided, unguided, cameras, tiles = [], [], [], [], []
    bar = Progress(len(names), label="image-guided", enabled=progress)
    for name in names:
        parts = reference_of(name)
        camera = guide_camera(textures, name, seed)
        guide = render_guide(textures, parts, camera)
        foreground = guide[1] >= 0
        plain = Scene([TexturedMesh.plain(parts[p].mesh) for p in sorted(parts)])
        estimate = estimate_camera(plain, foreground, fov_deg=camera.fov_deg)
        known = silhouette_iou(plain.silhouette(camera, foreground.shape), foreground)
        cameras.append(
            {
                "known_iou": known,
                "estimated_iou": estimate.iou,
                "angle_error_deg": view_angle_error(estimate.camera, camera),
                "seconds": estimate.seconds,
            }
        )
        result = texture_against_guide(
            textures, dataset, latents, name, guide, camera, plain.normalization, k, seed, config.sampling
        )
        guided += result["guided"]
        unguided += result["unguided"]
        if len(rows) < sheet_shapes:
            tiles += [guide[0], *result["renders"]["guided"], *result["renders"]["unguided"]]
        rows.append({"shape": name, "guided": _mean(result["guided"]), "unguided": _mean(result["unguided"])})
        rows[-1]["camera"] = cameras[-1]
        bar.update(1)
    bar.close()
    g, u = _mean(guided), _mean(unguided)
    image = textures.config.image_condition
    if sheet is not None and tiles:
        Path(sheet).parent.mkdir(parents=True, exist_ok=True)
        save_png(sheet, contact_sheet(tiles, columns=1 + 2 * k))
    return {
        "guided": g,
        "unguided": u,
        "relative": {
            "masked_ssim_gain": g["masked_ssim"] / u["masked_ssim"] - 1.0,
            "histogram_emd_reduction": 1.0 - g["histogram_emd"] / u["histogram_emd"],
        },
        "dominant_colour": {
            "guided_nearer": float(
                np.mean([a["dominant_distance"] < b["dominant_distance"] for a, b in zip(guided, unguided)])
            ),
            "pairs": len(guided),
        },
        "shapes": len(names),
        "samples": k,
        "guidance": config.sampling.guidance,
        "temperature": config.sampling.temperature,
        "camera": {m: float(np.mean([c[m] for c in cameras])) for m in cameras[0]} if cameras else None,
        "per_shape": rows,
        "protocol": {
            "guide": f"the ground truth ({source}) from one random camera per shape near the evaluation views "
            f"({image.size} px)",
            "views": "each result rendered from the guide's camera, under the ground truth's unit cube",
            "masked_ssim": "scikit-image SSIM map averaged over the guide's foreground",
            "histogram_emd": "earth mover's distance of 64-bin L, a, b histograms over the foreground, summed",
            "dominant_colour": "Lab distance of the dominant colours (mean Lab of the most common bin of an 8^3 RGB "
            "grid over the foreground); guided_nearer: the share of the k x shapes pairs (guided and unguided with "
            "the same key) where the guided one's is nearer the guide's",
            "camera": "silhouette fit of the ground-truth parts to the guide's foreground vs the known camera",
        },
    }
