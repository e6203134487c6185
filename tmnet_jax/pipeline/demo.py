"""`tmnet demo`: what TM-NET does, in one command.

By default on the shipped run (`demo-chair`, `tmnet_jax.runs.shipped`), in minutes:
1. synthesize the run's held-out chairs that the demo shows (the same procedural chairs as in its training data
   set: same seed and indices, OUT/raw) and prepare them (OUT/dataset; they fall in the test split as before);
2. generate textured chairs from scratch (OUT/generated), texture the held-out chair with the most holes in its
   back (OUT/textured, so that the gallery shows alpha), texture it again guided by a render of another
   held-out chair (OUT/guided: its colours should carry over), interpolate two held-out chairs
   (OUT/interpolated);
3. a light evaluation (OUT/eval.json, `light_evaluation`) beside the shipped run's full one, and
   OUT/index.html, a gallery of every result.

`train_demo` (`tmnet demo --train`) runs the whole chain from scratch instead: synthesize 40
procedural shapes of a category, prepare them, train every stage with the category's tiny config shortened by
DEMO_OVERRIDES (OUT/run), the same results, the full `tmnet eval` and the gallery. Every step resumes: running
the demo again after an interruption continues where it stopped (finished stages are skipped).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.render import RenderOptions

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


SHIPPED_DEMO = "demo-chair"  # the shipped run `tmnet demo` shows (tmnet_jax.runs.shipped)
IMAGE_STAGE = "pixelsnail_top_seed"  # its config says whether the run's top priors are image-guided
DEFAULT_CONFIG = "tiny"  # the packaged config (tmnet_jax/configs/tiny.py)
DEMO_CATEGORIES = ("chair", "table", "car", "plane")


def demo_config_name(category: str) -> str:
    """The packaged tiny config of a category: tiny (chairs), tiny_table, tiny_car, tiny_plane."""
    if category not in DEMO_CATEGORIES:
        raise TmnetError(f"the demo runs on {', '.join(DEMO_CATEGORIES)}, not {category!r}")
    return DEFAULT_CONFIG if category == "chair" else f"{DEFAULT_CONFIG}_{category}"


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


@dataclass(frozen=True)
class DemoCounts:
    """How many results the demo makes: generated shapes, textures of the held-out shape (unguided and guided
    each), interpolation steps."""

    generate: int = 8
    texture: int = 4
    steps: int = 5


@dataclass
class Shown:
    """What the demo made from a run: each job's summary (generated, textured, guided (None without image-guided
    priors), interpolated), the shapes it used, and the wall seconds of each job."""

    generated: dict
    textured: dict
    guided: dict | None
    interpolated: dict
    held_out: str
    guide: str | None
    ends: tuple[str, str]
    seconds: dict[str, float]


def show_run(
    out: Path,
    workdir: Path,
    dataset,
    held_out: str,
    guide_shape: str | None,
    ends: tuple[str, str],
    *,
    counts: DemoCounts,
    render: RenderOptions,
    progress: bool,
) -> Shown:
    """Generate, texture held_out (a raw folder under OUT/raw), texture it guided by a render of guide_shape (when
    given) and interpolate the prepared shapes `ends`, each into its OUT folder."""
    from tmnet_jax.pipeline.generate import generate
    from tmnet_jax.pipeline.guided import GuideOptions
    from tmnet_jax.pipeline.interpolate import interpolate_shapes
    from tmnet_jax.pipeline.texture import texture_shape

    seconds: dict[str, float] = {}
    t0 = time.perf_counter()

    def lap(name: str) -> None:
        seconds[name] = round(time.perf_counter() - t0 - sum(seconds.values()), 1)

    shown = {"render": render, "progress": progress}
    generated = generate(workdir, counts.generate, out / "generated", **shown)
    lap("generate")
    textured = texture_shape(workdir, out / "raw" / held_out, counts.texture, out / "textured", **shown)
    lap("texture")
    guided = None
    if guide_shape is not None:
        guide = guide_render(dataset, guide_shape, out / "guide.png")
        request = GuideOptions(image=guide, best=True)
        guided = texture_shape(
            workdir, out / "raw" / held_out, counts.texture, out / "guided", guide_options=request, **shown
        )
    lap("guided")
    a, b = ends
    interpolated = interpolate_shapes(
        workdir, dataset.shape_dir(a), dataset.shape_dir(b), counts.steps, out / "interpolated", **shown
    )
    lap("interpolate")
    return Shown(generated, textured, guided, interpolated, held_out, guide_shape, ends, seconds)


def gallery_items(shown: Shown) -> list[dict]:
    """The demo gallery's cards of every result (generated, textured, guided, interpolated)."""
    from tmnet_jax.pipeline.results import gallery_item

    a, b = shown.ends
    return (
        [gallery_item(n, "generated", "generated") for n in shown.generated["shapes"]]
        + [gallery_item(n, f"texture of held-out {shown.held_out}", "textured") for n in shown.textured["results"]]
        + guided_items(shown.guided, shown.held_out, shown.guide)
        + [gallery_item(n, f"{a} -> {b}", "interpolated") for n in shown.interpolated["results"]]
    )


def shown_summary(shown: Shown) -> dict[str, Any]:
    """The summary.json fields of the results."""
    return {
        "generated": shown.generated["shapes"],
        "generated_holes": shown.generated["holes"],
        "textured": shown.textured["results"],
        "textured_shape": shown.held_out,
        "textured_holes": shown.textured["holes"],
        "guided": None
        if shown.guided is None
        else {"shape": shown.held_out, "guide": shown.guide} | shown.guided["guide"],
        "interpolated": {"a": shown.ends[0], "b": shown.ends[1], "steps": shown.interpolated["results"]},
    }


def guided_note(report: dict, category: str) -> list[str]:
    """The gallery note of an evaluation's image-guided numbers (none without them)."""
    if "image_guided" not in report:
        return []
    ig = report["image_guided"]
    return [
        f"Guided by a render of a held-out {category}, in its view over {ig['shapes']} shapes x {ig['samples']}: "
        f"masked SSIM {ig['guided']['masked_ssim']:.3f} guided vs {ig['unguided']['masked_ssim']:.3f} unguided, "
        f"Lab histogram EMD {ig['guided']['histogram_emd']:.2f} vs {ig['unguided']['histogram_emd']:.2f}; the "
        f"guided result's dominant colour is nearer the guide's in {ig['dominant_colour']['guided_nearer']:.0%} of "
        "the pairs."
    ]


# -- the shipped run ------------------------------------------------------------------------------------------


def light_evaluation(workdir, dataset, shown: Shown, data: dict, guided_k: int = 2, progress: bool = True) -> dict:
    """The demo's evaluation of its own results against the shipped run's data (provenance.json's
    "data_statistics"): the generated seed parts' hole counts against the training ones' (total variation
    distance), how many textures of the held-out shape kept holes, the generated shapes' seed colour distance
    against the held-out data's, and the image-guided evaluation on the prepared held-out shapes (guided_k
    samples each)."""
    from tmnet_jax.eval.config import EvalConfig
    from tmnet_jax.eval.guided import evaluate_image_guided
    from tmnet_jax.geometry.holes import total_variation
    from tmnet_jax.inference import load_run

    run = load_run(workdir)
    textures = run.textures
    seed = textures.plan.seed_name
    generated = shown.generated["holes"][seed]
    training = data["holes_training"]
    colour = [c for c in shown.generated["seed_colour_distance"] if c is not None]
    data_colour = data["seed_colour_distance_held_out"]["median"]
    report: dict[str, Any] = {
        "holes": {
            "part": seed,
            "generated": {
                "shapes": generated["of"],
                "holey_fraction": generated["with_holes"] / max(generated["of"], 1),
                "counts": generated["counts"],
            },
            "training": training,
            "total_variation": total_variation(generated["counts"], training["counts"]),
            "textured": {"shape": shown.held_out} | {k: shown.textured["holes"][seed][k] for k in ("with_holes", "of")},
        },
        "part_consistency": {
            "generated_median": float(np.median(colour)) if colour else None,
            "data_median": data_colour,
            "median_ratio": float(np.median(colour)) / data_colour if colour and data_colour else None,
        },
        "note": "the demo's own results; the training distribution and the data's colour distance come from the "
        "shipped run's provenance.json (data_statistics), its full `tmnet eval` is provenance.json's eval",
    }
    if textures.image_guided:
        config = EvalConfig(guided_k=guided_k)
        report["image_guided"] = evaluate_image_guided(run, dataset, dataset.split("test"), config, progress=progress)
    return report


def run_demo(
    out_dir: str | Path,
    *,
    run: str | Path = SHIPPED_DEMO,
    counts: DemoCounts = DemoCounts(),
    render: RenderOptions = RenderOptions(),
    workers: int = 2,
    progress: bool = True,
) -> dict[str, Any]:
    """The demo on a shipped run (see the module docstring) under out_dir; returns the summary (also
    OUT/summary.json). run: a shipped run's name or a run folder with the same provenance.json fields."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.prepare import PrepareConfig, prepare
    from tmnet_jax.data.procedural.synth import synthesize
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.pipeline.results import write_gallery, write_summary
    from tmnet_jax.runs.layout import RunLayout
    from tmnet_jax.runs.shipped import SHIPPED_RUNS, resolve_run

    out = Path(out_dir)
    workdir = resolve_run(run)
    if not workdir.is_dir():
        raise TmnetError(f"{workdir}: no such run folder, nor a shipped run ({', '.join(SHIPPED_RUNS)})")
    provenance = RunLayout(workdir).read_provenance()
    if provenance is None or "showcase" not in provenance:
        raise TmnetError(f"{workdir}: no provenance.json with a showcase; `tmnet demo --train` trains a run instead")
    data, show = provenance["data"], provenance["showcase"]
    name = provenance.get("name", str(run))
    t0 = time.perf_counter()
    names = list(dict.fromkeys([show["textured"], show["guide"], *show["interpolate"], *show["evaluate"]]))
    indices = [int(n.rsplit("_", 1)[1]) for n in names]
    synthesize(data["category"], data["num"], data["seed"], out / "raw", indices=indices)
    prepare(
        out / "raw",
        out / "dataset",
        PrepareConfig(data["category"], test_fraction=data["test_fraction"], split_seed=data["split_seed"],
                      bake=BakeConfig(l=data["l"])),
        workers=workers,
    )  # fmt: skip
    dataset = Dataset.open(out / "dataset")
    if sorted(dataset.split("test")) != sorted(names):
        raise TmnetError(
            f"{out / 'dataset'}: the showcase chairs are not all in the test split; was {workdir} changed?"
        )
    seconds = {"data": round(time.perf_counter() - t0, 1)}
    guide = show["guide"] if RunLayout(workdir).read_stage_config(IMAGE_STAGE).image_condition.enabled else None
    shown = show_run(out, workdir, dataset, show["textured"], guide, tuple(show["interpolate"]),
                     counts=counts, render=render, progress=progress)  # fmt: skip
    seconds |= shown.seconds
    t1 = time.perf_counter()
    report = light_evaluation(workdir, dataset, shown, provenance["data_statistics"], progress=progress)
    atomic_write_json(out / "eval.json", report)
    seconds["evaluate"] = round(time.perf_counter() - t1, 1)
    holes, colour = report["holes"], report["part_consistency"]
    full = provenance.get("eval", {})
    notes = [
        f"The shipped run {name} ({provenance['config']} config, {data['train']} training / {data['test']} held-out "
        f"procedural chairs; how it was made: `tmnet info {name}`). The chairs below come from it in "
        "this run of the demo; nothing was trained.",
        f"Generated backs with holes: {holes['generated']['holey_fraction']:.0%} (training backs: "
        f"{holes['training']['holey_fraction']:.0%}); total variation distance of the hole counts "
        f"{holes['total_variation']:.2f}. Textures of held-out {shown.held_out}, the held-out chair with the most "
        f"holes in its back, that kept holes: {holes['textured']['with_holes']} of {holes['textured']['of']}.",
        f"Seed colour distance (how far the other parts' colours are from the back's): median "
        f"{colour['generated_median']:.3f} generated vs {colour['data_median']:.3f} in the data.",
    ]
    notes += guided_note(report, "chair")
    if full:
        notes.append(f"The shipped run's full evaluation on its {data['test']} held-out chairs: " + full_line(full))
    write_gallery(out, f"tmnet demo: the shipped run {name}", gallery_items(shown), notes)
    summary = {
        "out": str(out),
        "run": name,
        "workdir": str(workdir),
        "category": data["category"],
        "config": provenance["config"],
        "shapes": {"shown": len(names)},
        "seconds": seconds,
        "total_seconds": round(time.perf_counter() - t0, 1),
        "eval": str(out / "eval.json"),
        "gallery": str(out / "index.html"),
    } | shown_summary(shown)
    write_summary(out, summary)
    return summary


def full_line(report: dict) -> str:
    """One line of a full `tmnet eval` report's headline numbers for the gallery notes."""
    h, c = report["holes"], report["part_consistency"]
    line = (
        f"holey generated backs {h['generated']['holey_fraction']:.0%} vs {h['training']['holey_fraction']:.0%} in "
        f"training (TVD {h['total_variation']:.2f}); re-texturings of holey held-out chairs that keep holes "
        f"{h['textured']['keep_fraction']:.0%}; seed colour distance {c['median_ratio']:.2f}x the data's"
    )
    if "image_guided" in report:
        ig = report["image_guided"]
        line += (
            f"; guided Lab EMD {ig['guided']['histogram_emd']:.1f} vs {ig['unguided']['histogram_emd']:.1f} unguided, "
            f"masked SSIM {ig['guided']['masked_ssim']:.3f} vs {ig['unguided']['masked_ssim']:.3f}"
        )
    return line + "."


# -- from scratch -------------------------------------------------------------------------------------------------


def train_demo(
    out_dir: str | Path,
    *,
    category: str = "chair",
    config_path: str | Path | None = None,
    overrides: tuple[str, ...] = DEMO_OVERRIDES,
    num_shapes: int = 40,
    workers: int = 2,
    counts: DemoCounts = DemoCounts(),
    render: RenderOptions = RenderOptions(),
    progress: bool = True,
) -> dict[str, Any]:
    """The demo from scratch (see the module docstring) under out_dir; returns the summary (also
    OUT/summary.json). category: the procedural shapes (config_path default: its tiny config; a config of another
    category is a TmnetError)."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.prepare import PrepareConfig, prepare
    from tmnet_jax.data.procedural.synth import synthesize
    from tmnet_jax.eval.config import EvalConfig
    from tmnet_jax.eval.holes import most_holes
    from tmnet_jax.eval.run import evaluate_run
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.pipeline.plots import plot_run
    from tmnet_jax.pipeline.results import write_gallery, write_summary
    from tmnet_jax.pipeline.stages import StageContext, all_stages, run_stages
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
    plan = PriorPlan.of(config)
    seed = plan.seed_name
    held_out = most_holes(dataset, test, plan.seed)
    # another held-out shape (a training one only when the test split has a single shape)
    guide_shape = next((n for n in test if n != held_out), train[0]) if config.image_condition.enabled else None
    shown = show_run(out, out / "run", dataset, held_out, guide_shape, (train[0], train[-1]),
                     counts=counts, render=render, progress=progress)  # fmt: skip
    seconds |= shown.seconds
    t1 = time.perf_counter()
    report = evaluate_run(
        out / "run", dataset, EvalConfig(views=render.views, size=render.size), out / "eval.json", progress=progress
    )
    seconds["evaluate"] = round(time.perf_counter() - t1, 1)
    seed_holes = shown.generated["holes"].get(seed, {"with_holes": 0, "of": 0})
    items = gallery_items(shown) + [plot_item(p.relative_to(out)) for p in plots]
    notes = [
        f"{len(train)} training / {len(test)} test procedural {plural}, {config_name} config with "
        f"{', '.join(overrides)}.",
        f"Autoencoding against the ground-truth {plural}: SSIM {report['autoencoding']['ssim_alpha']:.3f} without "
        f"colour, {report['autoencoding']['ssim_color']:.3f} in colour; texture PSNR {report['texture']['psnr']:.2f} "
        f"dB, texturing diversity (1 - SSIM) {report['diversity']['one_minus_ssim']:.3f}; all numbers in eval.json.",
        f"Generated shapes whose {seed} has holes: {seed_holes['with_holes']} of {seed_holes['of']}; "
        f"the textured held-out {category} is the test {category} with the most holes in its {seed} atlas.",
        "Full evaluation: " + full_line(report),
    ]
    notes += guided_note(report, category)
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
        "autoencoding_ssim_alpha": report["autoencoding"]["ssim_alpha"],
        "autoencoding_ssim_color": report["autoencoding"]["ssim_color"],
        "texture_psnr": report["texture"]["psnr"],
        "diversity": report["diversity"]["one_minus_ssim"],
    } | shown_summary(shown)
    write_summary(out, summary)
    return summary
