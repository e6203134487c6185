"""`tmnet texture`: shape-conditioned texturing of a given untextured shape.

The shape (a raw shape folder: one mesh per semantic part, named after the
category's part list; textures, if any, are ignored) is converted to the box
representation (registration, ACAP features, structure codes), each part's
geometry is encoded by its PartVAE, and K textures are sampled with the run's
priors (seed part first, the others conditioned on it; `Run.texture_one`).
Result k goes to OUT/<shape>_<k>/ (a textured result folder, as in `tmnet
generate`), OUT/index.html shows them all, OUT/summary.json holds the settings,
timings and the diversity of the K results (mean pairwise 1 - SSIM over the views).

With a guide image (`image`, a run with image-guided priors; `tmnet_jax.pipeline.guided`): every part is
sampled conditioned on its crop of the image, seen from the image's camera (`camera`, a camera file, or
estimated from the shape's silhouette). OUT/guide/ holds the image, the camera and the part masks over it;
each result folder also holds guide_view.png (the image beside the result rendered from that camera), the
gallery card; summary.json gives each result's masked SSIM to the image in that view (and LPIPS with
`lpips`), and with `best` the results are listed most similar first (by LPIPS when given, else SSIM).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.eval.diversity import pairwise_diversity
from tmnet_jax.eval.render_compare import render_lpips
from tmnet_jax.geometry.image_metrics import masked_ssim
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import RenderOptions
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.inference import load_run
from tmnet_jax.pipeline.guided import (
    GuideOptions,
    check_guided_run,
    guide_view,
    prepare_guide,
    render_in_guide_view,
    write_guide,
)
from tmnet_jax.pipeline.results import gallery_item, holes_summary, write_gallery, write_summary, write_textured
from tmnet_jax.progress import Progress
from tmnet_jax.sampling.options import SamplingOptions


def texture_shape(
    workdir: str | Path,
    shape_dir: str | Path,
    num: int,
    out: str | Path,
    *,
    seed: int = 0,
    options: SamplingOptions = SamplingOptions(),
    vgg16: str | Path | None = None,
    render: RenderOptions = RenderOptions(),
    guide_options: GuideOptions | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Sample `num` textures for the shape in `shape_dir` into `out` (see the module docstring); returns the summary.
    guide_options: the guide image (see the module docstring; None: unguided), followed with classifier-free
    guidance of strength `options.guidance`; every input is checked before anything is written."""
    g = guide_options or GuideOptions()
    image, camera, best, lpips = g.image, g.camera, g.best, g.lpips
    if num < 1:
        raise ShapeError(f"--num must be at least 1, got {num}")
    if image is None and (camera is not None or best):
        raise ShapeError("--camera and --best need a guide image (--image)")
    run = load_run(workdir, vgg16=vgg16)
    guide = None
    if image is not None:
        check_guided_run(run.textures, workdir)
    shape = run.boxed_input(shape_dir)
    if image is not None:
        settings = run.textures.config.image_condition
        meshes = {p: TexturedMesh.plain(m) for p, m in shape.meshes.items()}
        guide = prepare_guide(image, meshes, len(run.part_names), settings.size, settings.crop, camera)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if guide is not None:
        write_guide(out, guide, run.part_names)
    names, renders, seconds, items, transparent, scores = [], [], [], [], [], []
    bar = Progress(num, label="texture", enabled=progress)
    for k in range(num):
        t1 = time.perf_counter()
        crops = None if guide is None else guide.crops
        result = run.texture_one(shape, k, seed, options, crops)
        renders.append(write_textured(out / result.name, result, render.views, render.size))
        transparent.append(result.record)
        names.append(result.name)
        item = gallery_item(result.name, f"texture {k}")
        if guide is not None:
            scores.append(guide_similarity(guide, result, out / result.name, lpips))
            item = item | {"image": f"{result.name}/{GUIDE_VIEW}", "caption": f"texture {k}: {scores[-1]['text']}"}
            item["links"] = {"preview": f"{result.name}/preview.png", **item["links"]}
        items.append(item)
        seconds.append(time.perf_counter() - t1)
        bar.update(1)
    bar.close()
    order = list(range(num))
    if best:
        key = "lpips" if lpips is not None else "masked_ssim"
        order.sort(key=lambda k: scores[k][key] if key == "lpips" else -scores[k][key])
    title = f"tmnet texture: {num} textures of {shape.name} ({workdir}, seed {seed})"
    guide_items = [] if guide is None else guide_cards(guide)
    write_gallery(
        out, title + (f", guided by {Path(image).name}" if guide else ""), guide_items + [items[k] for k in order]
    )
    summary = {
        "workdir": str(workdir),
        "shape": str(shape_dir),
        "num": num,
        "seed": seed,
        "sampling": options.record(),
        "results": names,
        "parts": [run.part_names[i] for i in np.flatnonzero(shape.exists)],
        "registration_seconds": shape.registration_seconds,
        "seconds_per_texture": seconds,
        "diversity_1_minus_ssim": pairwise_diversity(renders),
        "holes": holes_summary(transparent),
    }
    if guide is not None:
        summary["guide"] = guide.record() | {"guidance": options.guidance}
        summary["guide_similarity"] = {names[k]: {m: v for m, v in scores[k].items() if m != "text"} for k in order}
        summary["ranked"] = [names[k] for k in order] if best else None
    write_summary(out, summary)
    return summary


GUIDE_VIEW = "guide_view.png"


def guide_similarity(guide, result, folder: Path, lpips=None) -> dict[str, Any]:
    """A result's render from the guide camera beside the image (folder/guide_view.png), and its masked SSIM to
    the image over the foreground (and LPIPS with a model)."""
    view = render_in_guide_view(guide, list(result.parts.values()))
    save_png(folder / GUIDE_VIEW, guide_view(guide, view))
    out = {"masked_ssim": round(masked_ssim(guide.image, view, guide.foreground), 5)}
    text = f"SSIM {out['masked_ssim']:.3f} to the image in its view"
    if lpips is not None:
        out["lpips"] = round(float(render_lpips(lpips, [guide.image], [view])[0]), 5)
        text += f", LPIPS {out['lpips']:.3f}"
    return out | {"text": text}


def guide_cards(guide) -> list[dict]:
    """The gallery cards of the guide: the image with its part masks."""
    return [
        {
            "name": "guide",
            "image": "guide/masks.png",
            "caption": f"{guide.path.name}, parts seen in it; silhouette IoU {guide.iou:.3f} "
            f"({'estimated' if guide.estimated else 'given'} camera)",
            "links": {"image": f"guide/image{guide.path.suffix.lower() or '.png'}", "camera": "guide/camera.json"},
        }
    ]
