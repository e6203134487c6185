"""`tmnet info PATH`: what a folder is (a run, a prepared data set, raw shapes, results, a demo's output) and what
is in it."""

from __future__ import annotations

import argparse

from tmnet_jax.cli.common import run_folder


def _info(args: argparse.Namespace) -> int:
    from tmnet_jax.fileio import dumps_json
    from tmnet_jax.pipeline.info import describe
    from tmnet_jax.pipeline.info_text import info_lines

    info = describe(args.path)
    print(dumps_json(info) if args.json else "\n".join(info_lines(info)))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "info",
        help="what a folder is (run, data set, raw shapes, results, demo output) and what is in it",
        description=(
            "Say what PATH is and what it holds. A run folder: category, l, the data set it trains on, the seed part, "
            "whether the top priors are image-guided, each stage with its newest checkpoint step, its configured "
            "steps and its held-out numbers (RUN/<stage>/eval.json), and RUN/provenance.json when there is one. A "
            "prepared data set: category, l, shapes and splits. Raw shapes: how many, and their category. Results "
            "of generate, texture or interpolate: how many, of which kind, from which run. A demo's output: one "
            "line per thing in it. Any other folder is an error (exit status 2) that names a folder in it, or the "
            "one above it, of these kinds, if there is one."
        ),
    )
    p.add_argument(
        "path",
        metavar="PATH",
        type=run_folder,
        help="a run, data set, raw shapes, results or demo output folder, or a shipped run's name (demo-chair)",
    )
    p.add_argument("--json", action="store_true", help="print the description as JSON")
    p.set_defaults(func=_info)
