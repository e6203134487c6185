"""`tmnet generate`: sample textured shapes (or, with --geometry-only, untextured ones) from a trained run.

Textured: for each sample k (deterministic per (seed, k), so a second process with
the same seed reproduces it) OUT/shape_<seed>_<k>/ is a textured result folder
(`tmnet_jax.pipeline.results`); OUT/index.html is a gallery of every result,
OUT/summary.json the settings, the geometry checks, per part how many shapes have
holes ("holes", with their hole-count distribution), each shape's seed colour distance
("seed_colour_distance", `tmnet_jax.eval.generation.seed_coherence`) and timings.

Geometry only: OUT/shape_<seed>_<k>/ is a geometry-only result folder,
OUT/contact_sheet.png tiles the previews, OUT/summary.json holds the checks of
`sample_checks` (and `novelty` when a data set is given).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from tmnet_jax.eval.generation import seed_coherence
from tmnet_jax.eval.geometry import novelty, sample_checks
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import RenderOptions, contact_sheet
from tmnet_jax.inference import load_run
from tmnet_jax.inference.shapes import sample_name, structure_record
from tmnet_jax.pipeline.labels import caption
from tmnet_jax.pipeline.results import (
    gallery_item,
    holes_summary,
    write_gallery,
    write_geometry,
    write_summary,
    write_textured,
)
from tmnet_jax.progress import Progress
from tmnet_jax.sampling.options import SamplingOptions


def generate_geometry(
    workdir: str | Path,
    num: int,
    out: str | Path,
    *,
    seed: int = 0,
    temperature: float = 1.0,
    mirror: bool = True,
    floor: bool = True,
    dataset=None,
    sheet: int = 16,
    progress: bool = True,
) -> dict[str, Any]:
    """Sample `num` untextured shapes and write them under `out` (see the module docstring); returns the summary."""
    run = load_run(workdir)
    parts = run.part_names
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    samples, tiles = [], []
    bar = Progress(num, label="generate", enabled=progress)
    for k in range(num):
        sample = run.generate_geometry(1, seed, temperature, mirror=mirror, floor=floor, start=k)[0]
        samples.append(sample)
        image = write_geometry(out / sample_name(seed, k), sample, structure_record(sample, parts), parts)
        if k < sheet:
            tiles.append(caption(image, sample_name(seed, k)))
        bar.update(1)
    bar.close()
    if tiles:
        save_png(out / "contact_sheet.png", contact_sheet(tiles, columns=min(4, len(tiles))))
    summary = {
        "workdir": str(workdir),
        "num": num,
        "seed": seed,
        "temperature": temperature,
        "mirror": mirror,
        "floor": floor,
        "shapes": [sample_name(seed, k) for k in range(num)],
        "checks": sample_checks(samples, parts),
    }
    if dataset is not None:
        summary["novelty"] = novelty(samples, dataset, progress=progress)
    write_summary(out, summary)
    return summary


# shapes drawn together by `tmnet generate`: more fills the matmuls better (8 shapes: the others' priors run
# on about 32 maps at once); the memory grows with it, mostly the TextureVAE decoder's activations
DEFAULT_BATCH_SHAPES = 8


def generate(
    workdir: str | Path,
    num: int,
    out: str | Path,
    *,
    seed: int = 0,
    options: SamplingOptions = SamplingOptions(),
    vgg16: str | Path | None = None,
    render: RenderOptions = RenderOptions(),
    batch: int = DEFAULT_BATCH_SHAPES,
    progress: bool = True,
) -> dict[str, Any]:
    """Sample `num` textured shapes from scratch into `out` (see `Run.generate_batch`), `batch` shapes drawn
    together (the results do not depend on it); returns the summary. seconds_per_shape: a batch's wall time
    shared out over its shapes."""
    run = load_run(workdir, vgg16=vgg16)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    samples, items, seconds, transparent, colour = [], [], [], [], []
    bar = Progress(num, label="generate", enabled=progress)
    for start in range(0, num, batch):
        t0 = time.perf_counter()
        results = run.generate_batch(list(range(start, min(num, start + batch))), seed, options)
        for result in results:
            write_textured(out / result.name, result, render.views, render.size)
            samples.append(result.geometry)
            transparent.append(result.record)
            textures = {p: t["patches"] for p, t in result.textures.items()}
            colour.append(seed_coherence(textures, run.textures.plan.seed))
            items.append(gallery_item(result.name, f"{int(result.geometry.exists.sum())} parts"))
        seconds += [(time.perf_counter() - t0) / len(results)] * len(results)
        bar.update(len(results))
    bar.close()
    title = f"tmnet generate: {num} shapes from {workdir} (seed {seed}, temperature {options.temperature})"
    write_gallery(out, title, items)
    summary = {
        "workdir": str(workdir),
        "num": num,
        "seed": seed,
        "sampling": options.record(),
        "shapes": [sample_name(seed, k) for k in range(num)],
        "checks": sample_checks(samples, run.part_names),
        "holes": holes_summary(transparent),
        "seed_colour_distance": colour,
        "seconds_per_shape": seconds,
    }
    write_summary(out, summary)
    return summary
