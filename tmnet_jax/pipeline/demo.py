"""`tmnet demo`: the whole system on embedded data, in one command.

1. synthesize procedural textured shapes of one category (chairs by default; tables, cars, planes) (OUT/raw)
   and prepare them (OUT/dataset);
2. train every stage (`train all`) with the category's tiny config shortened by DEMO_OVERRIDES (OUT/run);
3. generate textured shapes from scratch (OUT/generated), texture a held-out
   shape (OUT/textured: the test shape with the most holes in its seed part's atlas, so
   that the gallery shows alpha), texture it again guided by a render of a different
   held-out shape (OUT/guided: its colours should carry over; the run's top priors are
   image-guided), interpolate two shapes (OUT/interpolated);
4. evaluate the run (OUT/eval.json) and write OUT/index.html, a gallery of every result.

Every step resumes: running the demo again after an interruption continues
where it stopped (finished stages are skipped).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import TmnetError

# The tiny config's stages, shortened so that the whole demo takes under 30 minutes on 2 CPU cores.
DEMO_OVERRIDES = (
    "part_vae_train.steps=400",
    "sp_vae_train.steps=800",
    "texture_train.steps=500",
    "prior_top_train.steps=150",
    # the bottom priors gain most from more steps: held-out NLL 3.3 / 3.1 -> 2.7 / 2.2 bits per token (seed / others)
    # from 100 to 200 steps;
    # the top seed prior, on one part per chair, overfits beyond 150 (2.7 -> 4.3 bits at 300)
    "prior_bottom_train.steps=200",
    # the top priors take a guide image too (unguided sampling stays: zero crops), for the guided texturing
    "image_condition.enabled=true",
)


DEFAULT_CONFIG = "tiny"  # the packaged config (tmnet_jax/configs/tiny.py)
DEMO_CATEGORIES = ("chair", "table", "car", "plane")


def demo_config_name(category: str) -> str:
    """The packaged tiny config of a category: tiny (chairs), tiny_table, tiny_car, tiny_plane."""
    if category not in DEMO_CATEGORIES:
        raise TmnetError(f"the demo runs on {', '.join(DEMO_CATEGORIES)}, not {category!r}")
    return DEFAULT_CONFIG if category == "chair" else f"{DEFAULT_CONFIG}_{category}"


def most_holes(dataset, names: list[str], part: str) -> str:
    """The shape of `names` (of a Dataset) whose prepared `part` atlas has the largest fraction of transparent
    texels (the first on ties, or when none has the part)."""
    from tmnet_jax.geometry.box import atlas_to_patches, transparent_fraction

    index = dataset.parts.index(part)

    def holes(name: str) -> float:
        if not dataset.geometry(name)["exists"][index]:
            return -1.0
        return transparent_fraction(atlas_to_patches(dataset.atlas(name, part)))

    scores = [holes(n) for n in names]
    return names[int(np.argmax(scores))]


GUIDE_CAMERA = (30.0, 20.0, 3.0)  # azimuth, elevation (degrees), distance: front-left, the back and seat in view
GUIDE_SIZE = 192


def guide_render(dataset, name: str, path: Path) -> Path:
    """A render of a prepared shape's ground truth from GUIDE_CAMERA, written to path (the demo's guide image)."""
    from tmnet_jax.data.references import reference_parts
    from tmnet_jax.geometry.cameras import orbit_camera
    from tmnet_jax.geometry.png import save_png
    from tmnet_jax.geometry.render import Scene

    parts = reference_parts(dataset)[0](name)
    save_png(path, Scene([parts[p] for p in sorted(parts)]).render(orbit_camera(*GUIDE_CAMERA), GUIDE_SIZE))
    return path


def guided_items(guided: dict | None, shape: str, guide: str | None) -> list[dict]:
    """The demo gallery's cards of the guided texturing: the guide with its masks, then every result beside it."""
    from tmnet_jax.pipeline.results import gallery_item

    if guided is None:
        return []
    iou = guided["guide"]["silhouette_iou"]
    cards = [
        {
            "name": f"guide: {guide}",
            "image": "guided/guide/masks.png",
            "caption": f"render of held-out {guide}, masks of {shape}'s parts; silhouette IoU {iou:.3f}",
            "links": {"image": "guided/guide/image.png", "camera": "guided/guide/camera.json"},
        }
    ]
    for name in guided["ranked"]:
        item = gallery_item(
            name, f"{shape} guided by {guide}: SSIM {guided['guide_similarity'][name]['masked_ssim']:.3f}", "guided"
        )
        cards.append(item | {"image": f"guided/{name}/guide_view.png"})
    return cards


def plot_item(png: Path) -> dict:
    """The demo gallery's card of one stage's training plot (a path relative to the demo's folder)."""
    return {
        "name": f"training: {png.stem}",
        "image": png.as_posix(),
        "caption": "logged metrics (raw and smoothed) and the stage's evaluation",
        "links": {"SVG": png.with_suffix(".svg").as_posix()},
    }


def run_demo(
    out_dir: str | Path,
    *,
    category: str = "chair",
    config_path: str | Path | None = None,
    overrides: tuple[str, ...] = DEMO_OVERRIDES,
    num_shapes: int = 40,
    workers: int = 2,
    generate_num: int = 8,
    texture_num: int = 4,
    steps: int = 5,
    views: int = 12,
    size: int = 256,
    progress: bool = True,
) -> dict[str, Any]:
    """Run the demo (see the module docstring) under out_dir; returns the summary (also OUT/summary.json).
    category: the procedural shapes (config_path default: its tiny config; a config of another category is a
    TmnetError)."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.prepare import PrepareConfig, prepare
    from tmnet_jax.data.synth import synthesize
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.pipeline.evaluate import evaluate_run
    from tmnet_jax.pipeline.generate import generate
    from tmnet_jax.pipeline.interpolate import interpolate_shapes
    from tmnet_jax.pipeline.plots import plot_run
    from tmnet_jax.pipeline.results import gallery_item, write_gallery, write_summary
    from tmnet_jax.pipeline.stages import StageContext, all_stages, run_stages
    from tmnet_jax.pipeline.texture import texture_shape
    from tmnet_jax.progress import Progress
    from tmnet_jax.runs.config import load_config, override
    from tmnet_jax.runs.priors import PriorPlan

    out = Path(out_dir)
    config_name = config_path or demo_config_name(category)
    config = override(load_config(config_name), list(overrides))
    if config.category != category:
        raise TmnetError(f"{config_name}: a {config.category} config, but the demo's category is {category}")
    plural = f"{category}s"
    seconds: dict[str, float] = {}
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        seconds[name] = round(time.perf_counter() - t0 - sum(seconds.values()), 1)

    synthesize(config.category, num_shapes, 0, out / "raw")
    bar = Progress(num_shapes, "prepare", enabled=progress)
    prepare(
        out / "raw",
        out / "dataset",
        PrepareConfig(config.category, test_fraction=0.15, bake=BakeConfig(l=config.l)),
        workers=workers,
        progress=lambda name, reason: bar.update(shape=name),
    )
    bar.close()
    dataset = Dataset.open(out / "dataset")
    train, test = dataset.split("train"), dataset.split("test")
    if len(train) < 2 or not test:
        raise TmnetError(f"{out / 'dataset'}: {len(train)} train / {len(test)} test shapes; the demo needs more shapes")
    lap("data")
    run_stages(all_stages(config), StageContext(config, dataset, out / "run", progress=progress))
    plots = plot_run(out / "run")
    lap("training")
    generated = generate(out / "run", generate_num, out / "generated", views=views, size=size, progress=progress)
    lap("generate")
    seed = PriorPlan.of(config).seed_name
    held_out = most_holes(dataset, test, seed)
    textured = texture_shape(
        out / "run", out / "raw" / held_out, texture_num, out / "textured", views=views, size=size, progress=progress
    )
    lap("texture")
    guided, guide_shape = None, None
    if config.image_condition.enabled:
        # another held-out shape (a training one only when the test split has a single shape)
        guide_shape = next((n for n in test if n != held_out), train[0])
        guide = guide_render(dataset, guide_shape, out / "guide.png")
        guided = texture_shape(out / "run", out / "raw" / held_out, texture_num, out / "guided", views=views,
                               size=size, image=guide, best=True, progress=progress)  # fmt: skip
    lap("guided")
    a, b = train[0], train[-1]
    interpolated = interpolate_shapes(
        out / "run",
        dataset.shape_dir(a),
        dataset.shape_dir(b),
        steps,
        out / "interpolated",
        views=views,
        size=size,
        progress=progress,
    )
    lap("interpolate")
    report = evaluate_run(out / "run", dataset, out / "eval.json", views=views, size=size, progress=progress)
    lap("evaluate")
    seed_holes = generated["holes"].get(seed, {"with_holes": 0, "of": 0})
    items = (
        [gallery_item(n, "generated", "generated") for n in generated["shapes"]]
        + [gallery_item(n, f"texture of held-out {held_out}", "textured") for n in textured["results"]]
        + guided_items(guided, held_out, guide_shape)
        + [gallery_item(n, f"{a} -> {b}", "interpolated") for n in interpolated["results"]]
        + [plot_item(p.relative_to(out)) for p in plots]
    )
    notes = [
        f"{len(train)} training / {len(test)} test procedural {plural}, {config_name} config with "
        f"{', '.join(overrides)}.",
        f"Autoencoding against the ground-truth {plural}: SSIM {report['autoencoding']['ssim_alpha']:.3f} without "
        f"colour, {report['autoencoding']['ssim_color']:.3f} in colour; texture PSNR {report['texture']['psnr']:.2f} "
        f"dB, texturing diversity (1 - SSIM) {report['diversity']['one_minus_ssim']:.3f}; all numbers in eval.json.",
        f"Generated shapes whose {seed} has holes (transparent texels): {seed_holes['with_holes']} of "
        f"{seed_holes['of']}; "
        f"the textured held-out {category} is the test {category} with the most holes in its {seed} atlas.",
    ]
    if "image_guided" in report:
        ig = report["image_guided"]
        notes.append(
            f"Guided by a render of a held-out {category}, in its view over {ig['shapes']} shapes x {ig['samples']}: "
            f"masked SSIM {ig['guided']['masked_ssim']:.3f} guided vs {ig['unguided']['masked_ssim']:.3f} unguided, "
            f"Lab histogram EMD {ig['guided']['histogram_emd']:.2f} vs {ig['unguided']['histogram_emd']:.2f}."
        )
    write_gallery(out, "tmnet demo", items, notes)
    summary = {
        "out": str(out),
        "category": category,
        "config": str(config_name),
        "overrides": list(overrides),
        "shapes": {"train": len(train), "test": len(test)},
        "seconds": seconds,
        "total_seconds": round(time.perf_counter() - t0, 1),
        "eval": str(out / "eval.json"),
        "gallery": str(out / "index.html"),
        "generated": generated["shapes"],
        "generated_holes": generated["holes"],
        "textured": textured["results"],
        "textured_shape": held_out,
        "textured_holes": textured["holes"],
        "guided": None if guided is None else {"shape": held_out, "guide": guide_shape} | guided["guide"],
        "interpolated": {"a": a, "b": b, "steps": interpolated["results"]},
        "autoencoding_ssim_alpha": report["autoencoding"]["ssim_alpha"],
        "autoencoding_ssim_color": report["autoencoding"]["ssim_color"],
        "texture_psnr": report["texture"]["psnr"],
        "diversity": report["diversity"]["one_minus_ssim"],
    }
    write_summary(out, summary)
    return summary
