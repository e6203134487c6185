"""`tmnet reproduce TABLE`: train, evaluate and tabulate one of the paper's tables (pipeline/reproduce.py)."""

from __future__ import annotations

import argparse

from tmnet_jax.cli.common import QUIET, bounded


def _reproduce(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.reproduce import reproduce

    report = reproduce(
        args.table,
        args.data,
        args.workdir,
        weights=args.weights,
        scale=args.scale,
        workers=args.workers,
        progress=not args.quiet,
    )
    print(f"{args.table}: {len(report['rows'])} variants; {args.workdir}/{args.table}.md and .json")
    return 0


def register(sub) -> None:
    from tmnet_jax.pipeline.reproduce import SCALES, TABLES, WEIGHT_FILES

    p = sub.add_parser(
        "reproduce",
        parents=[QUIET],
        help="reproduce one of the paper's tables: train what it needs, evaluate, tabulate beside the paper",
        description=(
            "Train the runs a table of the paper needs on a prepared data set (re-baking it at other atlas "
            "resolutions for table-5), evaluate them with the paper's protocol and write WORKDIR/TABLE.md and .json "
            "with this run's numbers beside the paper's. table-2: autoencoding SSIM without colour; table-3: FID / "
            "KID; table-4: texturing diversity and a fooling-rate study page; table-5: autoencoding by l; fig-16: "
            "image-guided texturing against unguided, in the guide image's view; fig-19: "
            "the seed part; fig-21: the seed-texture condition. Resumes after a kill: finished stages and "
            "evaluations are kept."
        ),
    )
    p.add_argument("table", choices=TABLES, help="which table or figure")
    p.add_argument("--data", required=True, help="prepared data set (its manifest names the raw folder)")
    p.add_argument("--workdir", required=True, help="folder for the runs, re-baked data, results and tables")
    p.add_argument(
        "--weights",
        metavar="DIR",
        help=f"folder of feature-network weights: {WEIGHT_FILES['fid']} (FID / KID) and {WEIGHT_FILES['lpips']} "
        "(LPIPS); the numbers whose weights are missing are n/a",
    )
    p.add_argument(
        "--scale",
        choices=tuple(SCALES),
        default="cpu",
        help="paper: the category's config and the paper's schedule; cpu: the tiny config, short (default)",
    )
    p.add_argument("--workers", type=bounded(int, 1, 256), default=2, help="processes for re-baking (default 2)")
    p.set_defaults(func=_reproduce)
