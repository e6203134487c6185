"""`tmnet demo`: the whole system on embedded data."""

from __future__ import annotations

import argparse

from tmnet_jax.cli.common import COUNT, RENDER, bounded


def _demo(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.demo import DEMO_OVERRIDES, run_demo

    summary = run_demo(
        args.out,
        category=args.category,
        config_path=args.config,
        overrides=DEMO_OVERRIDES + tuple(args.set or ()),
        num_shapes=args.shapes,
        generate_num=args.generate,
        views=args.views,
        size=args.size,
        progress=not args.quiet,
    )
    steps = ", ".join(f"{k} {v / 60:.1f} min" for k, v in summary["seconds"].items())
    print(
        f"demo done in {summary['total_seconds'] / 60:.1f} min ({steps}): {summary['shapes']['train']} train / "
        f"{summary['shapes']['test']} test {summary['category']}s; autoencoding SSIM "
        f"{summary['autoencoding_ssim_alpha']:.3f} (alpha) / "
        f"{summary['autoencoding_ssim_color']:.3f} (colour), texture PSNR "
        f"{summary['texture_psnr']:.2f} dB, texturing diversity {summary['diversity']:.3f}"
    )
    print(f"gallery: {summary['gallery']}; numbers: {summary['eval']}; everything under {summary['out']}/")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "demo",
        parents=[RENDER],
        help="the whole system on embedded data, in one command",
        description=(
            "Synthesize procedural textured shapes (chairs by default, or tables, cars, planes), prepare them, train "
            "every stage (the category's tiny config, shortened), then generate textured shapes, texture a held-out "
            "shape, interpolate two shapes, evaluate, and write a gallery "
            "(OUT/index.html). About 18 minutes on 2 CPU cores; running it again resumes."
        ),
    )
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    p.add_argument(
        "--category",
        choices=["chair", "table", "car", "plane"],
        default="chair",
        help="the procedural shapes (default chair)",
    )
    p.add_argument(
        "--config",
        help="run config: a packaged name (tiny, chair, ...) or a file of the same category (default: the category's "
        "tiny config: tiny, tiny_table, tiny_car, tiny_plane)",
    )
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a config field after the demo's own (repeatable)"
    )
    p.add_argument(
        "--shapes", type=bounded(int, 2, 1_000_000), default=40, help="procedural shapes to synthesize (default 40)"
    )
    p.add_argument("--generate", type=COUNT, default=8, help="shapes to generate (default 8)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_demo)
