"""`tmnet demo`: what TM-NET does, in one command (the shipped run, or `--train` from scratch)."""

from __future__ import annotations

import argparse

from tmnet_jax.cli.common import COUNT, RENDER, bounded, render_options, run_folder
from tmnet_jax.errors import TmnetError


def _demo(args: argparse.Namespace) -> int:
    if not args.train:
        given = [f for f, v in (("--category", args.category), ("--config", args.config), ("--set", args.set),
                                ("--shapes", args.shapes)) if v is not None]  # fmt: skip
        if given:
            raise TmnetError(f"{', '.join(given)}: options of `tmnet demo --train`; the shipped run is trained already")
        from tmnet_jax.pipeline.demo import DemoCounts, run_demo

        summary = run_demo(
            args.out,
            run=args.run,
            counts=DemoCounts(generate=args.generate),
            render=render_options(args),
            progress=not args.quiet,
        )
        minutes = summary["total_seconds"] / 60
        print(f"demo done in {minutes:.1f} min on the shipped run {summary['run']} ({_laps(summary)})")
    else:
        from tmnet_jax.pipeline.demo import DEMO_OVERRIDES, DemoCounts, train_demo

        summary = train_demo(
            args.out,
            category=args.category or "chair",
            config_path=args.config,
            overrides=DEMO_OVERRIDES + tuple(args.set or ()),
            num_shapes=args.shapes or 40,
            counts=DemoCounts(generate=args.generate),
            render=render_options(args),
            progress=not args.quiet,
        )
        print(
            f"demo done in {summary['total_seconds'] / 60:.1f} min ({_laps(summary)}): {summary['shapes']['train']} "
            f"train / {summary['shapes']['test']} test {summary['category']}s; autoencoding SSIM "
            f"{summary['autoencoding_ssim_alpha']:.3f} (alpha) / {summary['autoencoding_ssim_color']:.3f} (colour), "
            f"texture PSNR {summary['texture_psnr']:.2f} dB, texturing diversity {summary['diversity']:.3f}"
        )
    print(f"gallery: {summary['gallery']}; numbers: {summary['eval']}; everything under {summary['out']}/")
    return 0


def _laps(summary: dict) -> str:
    return ", ".join(f"{k} {v / 60:.1f} min" for k, v in summary["seconds"].items())


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        parents=[RENDER],
        help="what TM-NET does, in one command: the shipped run (or --train: everything from scratch)",
        description=(
            "On the shipped run (demo-chair, trained on 200 procedural chairs): synthesize and prepare the held-out "
            "chairs it shows, generate textured chairs, texture the held-out chair with the most holes in its back, "
            "texture it guided by a render of another chair, interpolate two chairs, evaluate the results and write "
            "a gallery (OUT/index.html); about 3 minutes on 2 CPU cores. With --train: synthesize procedural shapes "
            "(chairs by default, or tables, cars, planes), prepare them, train every stage (the category's tiny "
            "config, shortened), then the same results and the full evaluation; about 18 minutes on 2 CPU cores, "
            "and running it again resumes."
        ),
    )
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    p.add_argument("--run", type=run_folder, default="demo-chair", help="the shipped run shown (default demo-chair)")
    p.add_argument("--train", action="store_true", help="train every stage from scratch instead of the shipped run")
    p.add_argument(
        "--category",
        choices=["chair", "table", "car", "plane"],
        help="--train: the procedural shapes (default chair)",
    )
    p.add_argument(
        "--config",
        help="--train: run config, a packaged name (tiny, chair, ...) or a file of the same category (default: the "
        "category's tiny config: tiny, tiny_table, tiny_car, tiny_plane)",
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="--train: override a config field after the demo's own (repeatable)",
    )
    p.add_argument(
        "--shapes", type=bounded(int, 2, 1_000_000), help="--train: procedural shapes to synthesize (default 40)"
    )
    p.add_argument("--generate", type=COUNT, default=8, help="shapes to generate (default 8)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_demo)
