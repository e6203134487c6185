"""`tmnet interpolate`: a sequence of textured shapes between two prepared shapes, as in the paper.

Geometry is blended in the SP-VAE latent space, textures in the TextureVAE's
continuous z_e maps (`tmnet_jax.inference.Interpolation`). Inputs are prepared
shape folders (DATASET/shapes/<name>). OUT/step_<k>/ holds each step (a textured
result folder, as in `tmnet generate`), OUT/strip.png the previews side by side,
OUT/index.html the gallery, OUT/summary.json the settings.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import ShapeError
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import RenderOptions, contact_sheet
from tmnet_jax.inference import load_run
from tmnet_jax.pipeline.results import gallery_item, preview_index, write_gallery, write_summary, write_textured
from tmnet_jax.progress import Progress


def interpolate_shapes(
    workdir: str | Path,
    a: str | Path,
    b: str | Path,
    steps: int,
    out: str | Path,
    *,
    render: RenderOptions = RenderOptions(),
    progress: bool = True,
) -> dict[str, Any]:
    """Write `steps` shapes from a (t = 0) to b (t = 1) into `out` (see the module docstring); returns the summary."""
    if steps < 2:
        raise ShapeError(f"--steps must be at least 2 (the two ends), got {steps}")
    ends = load_run(workdir, priors=False).interpolation(a, b)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    previews, items, names = [], [], []
    bar = Progress(steps, label="interpolate", enabled=progress)
    for k, t in enumerate(np.linspace(0.0, 1.0, steps)):
        result = ends.at(k, t)
        images = write_textured(out / result.name, result, render.views, render.size)
        previews.append(images[preview_index(len(images))])
        names.append(result.name)
        items.append(gallery_item(result.name, f"t = {t:.2f}"))
        bar.update(1)
    bar.close()
    save_png(out / "strip.png", contact_sheet(previews, columns=len(previews)))
    write_gallery(out, f"tmnet interpolate: {ends.ends[0]['name']} -> {ends.ends[1]['name']} ({steps} steps)", items)
    summary = {
        "workdir": str(workdir),
        "a": str(a),
        "b": str(b),
        "steps": steps,
        "results": names,
        "latent_distance": ends.latent_distance,
    }
    write_summary(out, summary)
    return summary
