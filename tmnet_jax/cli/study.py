"""`tmnet study`: the fooling-rate study of Table 4 (tmnet_jax/pipeline/study.py)."""

from __future__ import annotations

import argparse
import sys

from tmnet_jax.cli.common import COUNT, JSON_FILE, SEED, SIZE, bounded
from tmnet_jax.errors import TmnetError


def _study(args: argparse.Namespace) -> int:
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.pipeline.study import score, write_study

    if args.score:
        if args.real or args.fake or args.out:
            raise TmnetError("tmnet study: --score takes answer files only (no --real, --fake or --out)")
        result = score(args.score)
        if args.json:
            atomic_write_json(args.json, result)
        for p in result["participants"]:
            print(f"{p['file']}: {p['answers']} answers, fooling rate {p['fooling_rate']:.1%}")
        print(
            f"fooling rate {result['fooling_rate']:.1%} +- {result['stderr']:.1%} (binomial standard error) over "
            f"{result['answers']} answers from {len(result['participants'])} file(s); 50 % = indistinguishable"
        )
        return 0
    if not (args.real and args.fake and args.out):
        raise TmnetError("tmnet study needs --real R --fake F --out DIR (or --score ANSWERS.csv ...)")
    record = write_study(
        args.real, args.fake, args.out, seed=args.seed, pairs=args.pairs, seconds=args.seconds, size=args.size
    )
    for item in record["skipped"]:
        print(f"tmnet: skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(
        f"study {record['study']}: {len(record['pairs'])} pairs, {args.seconds:g} s each; open {args.out}/index.html "
        f"in a browser, then score the downloaded CSVs with `tmnet study --score FILE.csv ...`"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "study",
        help="the fooling-rate study (Table 4): a self-contained web page, and scoring its answers",
        description=(
            "`tmnet study --real R --fake F --out DIR` writes DIR/index.html: one self-contained page (images "
            "inlined) that shows each real / generated pair for --seconds, asks which one was real, keeps the "
            "answers in the browser (a reloaded page resumes) and exports them as a CSV. R and F are folders of PNG "
            "images, result folders of `tmnet generate` / `tmnet texture` (their preview.png) or mesh shapes "
            "(rendered from the preview viewpoint). `tmnet study --score A.csv [B.csv ...]` gives the fooling rate: "
            "the share of answers that took the generated image for the real one."
        ),
    )
    p.add_argument("--real", help="folder of real images or shapes")
    p.add_argument("--fake", help="folder of generated images, results or shapes")
    p.add_argument("--out", help="folder for index.html and study.json")
    p.add_argument("--pairs", type=COUNT, help="pairs to show (default: one per generated image)")
    p.add_argument(
        "--seconds", type=bounded(float, 0.05, 60.0), default=1.0, help="seconds each pair is shown (default 1)"
    )
    p.add_argument("--size", type=SIZE, default=256, help="render size of shapes (default 256)")
    p.add_argument("--seed", type=SEED, default=0, help="seed of the pairing and the sides (default 0)")
    p.add_argument("--score", nargs="+", metavar="ANSWERS.csv", help="score these answer files instead")
    p.add_argument("--json", type=JSON_FILE, help="with --score: write the result here too")
    p.set_defaults(func=_study)
