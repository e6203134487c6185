"""The training stages as data: `tmnet train <stage>` and `tmnet train all` run the same descriptions.

Each `StageSpec` says what a stage is called, how it trains, how it is evaluated on
the held-out split and what it writes. `run_stages` trains the given stages in
order and, after each, writes its evaluation to RUN/<stage>/eval.json (single
process runs with a test split; `evaluate=False` skips it). `all_stages(config)` is
the paper's order (with per-part priors, one top and bottom pair per other part):

    part_vae/<group>  ->  sp_vae  ->  texture_vae  ->  encoded/  ->  pixelsnail_top_seed, pixelsnail_bottom_seed
                                                                 ->  pixelsnail_top_others, pixelsnail_bottom_others

(image-guided runs, `image_condition.enabled`: image_condition/, the guide renders, before the priors).

Every stage resumes from its newest checkpoint and a finished one is skipped, so
running a command again continues a killed run.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from tmnet_jax.data.dataset import Dataset, DatasetError
from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.geometry import evaluate_reconstruction
from tmnet_jax.eval.stages import evaluate_part_vaes, evaluate_prior, evaluate_sp_vae, evaluate_texture_vae
from tmnet_jax.fileio import FolderLock
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.layout import PART_VAE, SP_VAE, TEXTURE_VAE, RunLayout, prior_stage
from tmnet_jax.runs.priors import PriorPlan
from tmnet_jax.runs.restore import load_part_vaes, load_prior, load_texture_vaes
from tmnet_jax.runs.sources import prior_sources
from tmnet_jax.sampling.geometry import GeometryModel


@dataclass(frozen=True)
class StageContext:
    """What a stage runs on. options: stage-specific settings ("groups" for the PartVAEs, "encoded" for the
    priors' maps folder, "vgg16" for encoding)."""

    config: RunConfig
    dataset: Dataset
    workdir: Path
    mesh: Any = None
    progress: bool = True
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StageSpec:
    """One stage. name: its folder under RUN (or the encoded maps' folder); writes: what it leaves there;
    train(ctx) -> summary; evaluate(ctx, summary) -> its held-out report, written to RUN/<name>/eval.json (None:
    nothing to evaluate; evaluate None: a stage without evaluation); eval_line(report) -> one line for the terminal."""

    name: str
    writes: str
    train: Callable[[StageContext], dict[str, Any]]
    evaluate: Callable[[StageContext, dict[str, Any]], dict[str, Any] | None] | None = None
    eval_line: Callable[[dict[str, Any]], str] | None = None


# what every trained stage folder holds (docs/runs.md)
STAGE_FILES = "config.json, checkpoints/, metrics.jsonl, tensorboard/, eval.json"


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1%}"


# -- PartVAEs ----------------------------------------------------------------------------------------
def _train_part_vaes(ctx: StageContext) -> dict[str, Any]:
    from tmnet_jax.train.part_vae import train_part_vaes

    return train_part_vaes(
        ctx.config, ctx.dataset, ctx.workdir, groups=ctx.options.get("groups"), mesh=ctx.mesh, progress=ctx.progress
    )


def _eval_part_vaes(ctx: StageContext, summary: dict[str, Any]) -> dict[str, Any] | None:
    if not summary["latents"]:
        return None  # only some groups trained so far
    return evaluate_part_vaes(load_part_vaes(ctx.workdir), ctx.dataset, "test")


def _part_vae_line(ev: dict) -> str:
    groups = ", ".join(f"{g} {v['vertex_error']:.2%}" for g, v in ev["groups"].items())
    return (
        f"held-out {ev['parts']} parts: mean vertex error {ev['vertex_error']:.2%} of the part diagonal ({groups}); "
        f"features -> vertices alone {ev['roundtrip_error']:.2%}"
    )


# -- SP-VAE ------------------------------------------------------------------------------------------
def _train_sp_vae(ctx: StageContext) -> dict[str, Any]:
    from tmnet_jax.train.sp_vae import train_sp_vae

    return train_sp_vae(ctx.config, ctx.dataset, ctx.workdir, mesh=ctx.mesh, progress=ctx.progress)


def _eval_sp_vae(ctx: StageContext, summary: dict[str, Any]) -> dict[str, Any]:
    from tmnet_jax.data.loaders import StructureSource

    geometry = GeometryModel.load(ctx.workdir)
    codes = evaluate_sp_vae(
        geometry.sp_vae, StructureSource(ctx.dataset, "test", latents=RunLayout(ctx.workdir).latents_path)
    )
    shapes = evaluate_reconstruction(geometry, ctx.dataset, ctx.workdir, "test", progress=ctx.progress)
    return {"codes": codes, "shapes": shapes}


def _sp_vae_line(ev: dict) -> str:
    codes, shapes = ev["codes"], ev["shapes"]
    return (
        f"held-out {shapes['shapes']} shapes: Chamfer {shapes['chamfer']:.2%} of the diagonal, part existence "
        f"accuracy {codes['exists_accuracy']:.1%}, relations {codes['relation_accuracy']:.1%}"
    )


# -- TextureVAE and encoding ---------------------------------------------------------------------------
def _train_texture_vae(ctx: StageContext) -> dict[str, Any]:
    from tmnet_jax.train.texture_vae import train_texture_vae

    return train_texture_vae(ctx.config, ctx.dataset, ctx.workdir, mesh=ctx.mesh, progress=ctx.progress)


def _eval_texture_vae(ctx: StageContext, summary: dict[str, Any]) -> dict[str, Any]:
    vaes = load_texture_vaes(ctx.workdir)[0]
    return evaluate_texture_vae(vaes, ctx.dataset, "test") | {"checkpoint_step": vaes.checkpoint_step}


def texture_vae_line(result: dict) -> str:
    """One line of a TextureVAE evaluation (also `tmnet eval texture-vae`)."""
    return (
        f"held-out {result['split']} ({result['parts']} parts): PSNR {result['psnr']:.2f} dB, "
        f"alpha accuracy {result['alpha_accuracy']:.2%}, holes kept {_percent(result['hole_recall'])} "
        f"(precision {_percent(result['hole_precision'])}), perplexity top {result['perplexity_top']:.1f} "
        f"({result['perplexity_top_fraction']:.0%} of codes), bottom {result['perplexity_bottom']:.1f} "
        f"({result['perplexity_bottom_fraction']:.0%}), seam {result['seam']:.4f} (input {result['seam_input']:.4f})"
    )


def _encode(ctx: StageContext) -> dict[str, Any]:
    from tmnet_jax.train.encode import encode_dataset

    return encode_dataset(
        ctx.workdir, ctx.dataset, ctx.options.get("encoded"), vgg16=ctx.options.get("vgg16"), progress=ctx.progress
    )


# -- priors ---------------------------------------------------------------------------------------------
def _prior_spec(level: str, part: str) -> StageSpec:
    def train(ctx: StageContext) -> dict[str, Any]:
        from tmnet_jax.train.pixelsnail import train_prior

        try:
            return train_prior(
                ctx.config,
                ctx.dataset,
                ctx.workdir,
                level,
                part,
                encoded=ctx.options.get("encoded"),
                mesh=ctx.mesh,
                progress=ctx.progress,
            )
        except DatasetError as exc:
            if not PriorPlan.of(ctx.config).per_part or " parts among " not in str(exc):
                raise
            # a part no training shape has gets no prior of its own: generation gives it the seed's texture
            return {"stage": prior_stage(level, part), "skipped": str(exc)}

    def evaluate(ctx: StageContext, summary: dict[str, Any]) -> dict[str, Any] | None:
        if "skipped" in summary:
            return None
        model, config, step = load_prior(ctx.workdir, level, part)
        _, train_source, test = prior_sources(ctx.workdir, ctx.dataset, level, part, ctx.options.get("encoded"), config)
        return None if test is None else evaluate_prior(model, train_source, test) | {"checkpoint_step": step}

    return StageSpec(
        prior_stage(level, part),
        STAGE_FILES,
        train,
        evaluate,
        prior_line,
    )


def prior_line(result: dict) -> str:
    """One line of a prior's held-out evaluation."""
    return (
        f"held-out NLL {result['nll_bits_per_token']:.3f} bits/token over {result['tokens']} tokens; unigram "
        f"{result['unigram_bits_per_token']:.3f} ({result['reduction_vs_unigram']:.1%} lower)"
    )


PART_VAES = StageSpec(
    PART_VAE,
    "<group>/ per part group (like every stage), groups.json, normalizer.json, latents.npz, eval.json",
    _train_part_vaes,
    _eval_part_vaes,
    _part_vae_line,
)
SP_VAES = StageSpec(
    SP_VAE,
    STAGE_FILES,
    _train_sp_vae,
    _eval_sp_vae,
    _sp_vae_line,
)
TEXTURE_VAES = StageSpec(
    TEXTURE_VAE,
    STAGE_FILES,
    _train_texture_vae,
    _eval_texture_vae,
    texture_vae_line,
)
ENCODE = StageSpec("encoded", "<shape>.npz per shape, index.json", _encode)


def _image_condition(ctx: StageContext) -> dict[str, Any]:
    from tmnet_jax.train.image_condition import render_image_conditions

    return render_image_conditions(
        ctx.config, ctx.dataset, ctx.workdir, vgg16=ctx.options.get("vgg16"), progress=ctx.progress
    )


IMAGE_CONDITION = StageSpec(
    "image_condition", "<shape>.npz per shape (guide renders, part ids, cameras), index.json", _image_condition
)


def prior_spec(config: RunConfig, level: str, part: str) -> StageSpec:
    """The stage of one prior of a run; TmnetError when the run's plan has no such prior key."""
    PriorPlan.of(config).members(part)
    return _prior_spec(level, part)


def prior_specs(config: RunConfig) -> list[StageSpec]:
    """Every prior stage of a run, in training order (`PriorPlan.order`: the seed part's first)."""
    return [_prior_spec(level, part) for level, part in PriorPlan.of(config).order()]


def all_stages(config: RunConfig) -> list[StageSpec]:
    """`tmnet train all`: every stage of a run in the paper's order (the guide renders before the priors of an
    image-guided run)."""
    guides = [IMAGE_CONDITION] if config.image_condition.enabled else []
    return [PART_VAES, SP_VAES, TEXTURE_VAES, ENCODE, *guides, *prior_specs(config)]


def run_stages(
    specs: tuple[StageSpec, ...] | list[StageSpec],
    ctx: StageContext,
    *,
    evaluate: bool = True,
    report: Callable[[StageSpec, dict[str, Any]], None] | None = None,
) -> dict[str, Any]:
    """Train `specs` in order (see the module docstring). After each: its evaluation (when `evaluate`, the data
    set has a test split and this is a single-process run: summary["eval"] and RUN/<stage>/eval.json), then
    report(spec, summary). Returns {stage: summary} with each stage's `wall_seconds`, and `seconds` in all.

    The lead process holds RUN's lock throughout (a second process training in RUN stops with FolderBusyError)
    and binds RUN to the data set (`RunLayout.bind_dataset`; ctx.options["allow_other_data"] allows another)."""
    import jax

    if jax.process_index() != 0:
        return _run_stages(specs, ctx, evaluate, report)
    if (why := RunLayout(ctx.workdir).not_a_run()) is not None:  # e.g. a demo's OUT: its run is OUT/run
        raise TmnetError(why)
    with FolderLock(ctx.workdir, "run folder"):
        RunLayout(ctx.workdir).bind_dataset(ctx.dataset, bool(ctx.options.get("allow_other_data")))
        return _run_stages(specs, ctx, evaluate, report)


def _run_stages(specs, ctx: StageContext, evaluate: bool, report) -> dict[str, Any]:
    import jax

    results: dict[str, Any] = {}
    start = time.perf_counter()
    held_out = bool(ctx.dataset.split("test"))
    for spec in specs:
        t0 = time.perf_counter()
        summary = dict(spec.train(ctx))
        if evaluate and spec.evaluate is not None and held_out:
            if jax.process_count() > 1:
                summary["eval_skipped"] = "multi-process run"
            else:
                ev = spec.evaluate(ctx, summary)
                if ev is not None:
                    RunLayout(ctx.workdir).write_eval(spec.name, ev)
                    summary["eval"] = ev
        summary["wall_seconds"] = time.perf_counter() - t0
        results[spec.name] = summary
        if report is not None:
            report(spec, summary)
    results["seconds"] = time.perf_counter() - start
    return results
