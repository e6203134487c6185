"""`tmnet data ...`: synthesize, prepare (in shards), merge, import and summarise data sets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tmnet_jax.cli import data_import
from tmnet_jax.cli.common import COUNT, FRACTION, PATCH, QUIET, REGISTRATION, SEED, bounded, registration_config


def _synth(args: argparse.Namespace) -> int:
    from tmnet_jax.data.procedural.synth import synthesize
    from tmnet_jax.progress import Progress

    bar = Progress(args.num, f"synth {args.category}", enabled=not args.quiet)
    written = synthesize(
        args.category, args.num, args.seed, args.out, progress=lambda name: bar.update(shape=name), redo=args.redo
    )
    bar.close()
    print(f"{len(written)} procedural {args.category}s (seed {args.seed}) in {args.out}/")
    return 0


def _factors(text: str) -> tuple[float, float, float]:
    """argparse type of --scale: three factors from 0.5 to 2, "SX,SY,SZ"."""
    try:
        factors = tuple(float(x) for x in text.split(","))
    except ValueError:
        factors = ()
    if len(factors) != 3 or not all(0.5 <= f <= 2.0 for f in factors):
        raise argparse.ArgumentTypeError(f"expected three factors from 0.5 to 2, as SX,SY,SZ; got {text!r}")
    return factors


def _prepare(args: argparse.Namespace) -> int:
    from tmnet_jax.data.augment import AugmentConfig
    from tmnet_jax.data.prepare import PrepareConfig, parse_shard, prepare, raw_shapes, shape_jobs
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.progress import Progress

    shard = parse_shard(args.shard) if args.shard is not None else None
    get_category(args.category)
    config = PrepareConfig(
        category=args.category,
        test_fraction=args.test_fraction,
        split_seed=args.split_seed,
        registration=registration_config(args),
        bake=BakeConfig(l=args.l, alpha_threshold=args.alpha_threshold),
        augment=AugmentConfig(mirror=args.mirror, scales=tuple(args.scale or ())),
    )
    total = len(shape_jobs(raw_shapes(Path(args.raw), shard), config))
    bar = Progress(total, "prepare", enabled=not args.quiet)

    def progress(name, reason):
        bar.update(shape=name)
        if reason is not None:
            print(f"tmnet: skipped {name}: {reason}", file=sys.stderr)

    result = prepare(args.raw, args.out, config, workers=args.workers, progress=progress, redo=args.redo, shard=shard)
    bar.close()
    for name, why in result["redone"].items():
        print(f"tmnet: redid {name}: {why}", file=sys.stderr)
    of_shard = f" of shard {shard[0]}/{shard[1]}" if shard else ""
    print(
        f"{result['done']} shapes{of_shard} in {args.out}/ ({result['new']} new of which {len(result['redone'])} "
        f"redone, {result['skipped']} already done, {len(result['failed'])} failed, {result['seconds']:.1f} s); "
        f"failures in {Path(args.out) / 'report.json'}"
    )
    return 1 if result["failed"] and not result["done"] else 0  # a shard may hold no shape at all


def _merge(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.merge import merge
    from tmnet_jax.progress import Progress

    total = sum(len(Dataset.open(folder).shapes) for folder in args.datasets)
    bar = Progress(total, "merge", enabled=not args.quiet)
    r = merge(args.datasets, args.out, force=args.force, progress=lambda name: bar.update(shape=name))
    bar.close()
    print(
        f"{r['shapes']} shapes ({r['train']} train, {r['test']} test) of {len(args.datasets)} data sets in "
        f"{args.out}/ ({r['linked']} files hard-linked, {r['copied']} copied); {r['failed']} failed shapes listed "
        f"in {Path(args.out) / 'report.json'}"
    )
    return 0


def _import_tmnet(args: argparse.Namespace) -> int:
    from tmnet_jax.data.importers.tmnet_layout import import_tmnet, read_template_vertices
    from tmnet_jax.geometry.categories import get_category

    get_category(args.category)
    template = read_template_vertices(args.template)
    result = import_tmnet(args.src, args.category, template, args.out, l=args.l, redo=args.redo)
    for item in result["failed"]:
        print(f"tmnet: skipped {item['name']}: {item['reason']}", file=sys.stderr)
    print(f"{result['done']} shapes imported into {args.out}/, {len(result['failed'])} skipped (listed in report.json)")
    return 0 if result["done"] else 1


def _info(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import dumps_json

    info = Dataset.open(args.dataset).info()
    if args.json:
        print(dumps_json(info))
        return 0
    print(
        f"{info['root']}: {info['category']} data set, format {info['format_version']}, atlas l = {info['l']}, "
        f"{info['template_vertices']}-vertex boxes"
    )
    print(
        f"  {info['shapes']} shapes: {info['train']} train, {info['test']} test; {info['failed']} failed in report.json"
    )
    print("  parts present: " + ", ".join(f"{k} {v}" for k, v in info["part_counts"].items()))
    r = info["ranges"]
    print(
        f"  feature ranges (train): log R [{r['rot_min']:.4f}, {r['rot_max']:.4f}], S [{r['scale_min']:.4f}, "
        f"{r['scale_max']:.4f}]"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser("data", help="data set commands")
    data_sub = p.add_subparsers(dest="data_command", metavar="WHAT", required=True)
    p = data_sub.add_parser(
        "synth",
        parents=[QUIET],
        help="write a procedural textured data set (chairs, tables, cars or planes)",
        description=(
            "Write NUM procedural textured chairs, tables, cars or planes as raw shape folders (one OBJ + MTL + PNG "
            "per part, and shape.json) under OUT. Deterministic per seed; intact shapes already in OUT are kept (a "
            "damaged one is rewritten), so an interrupted run resumes."
        ),
    )
    p.add_argument("--category", choices=["chair", "table", "car", "plane"], required=True)
    p.add_argument("--num", type=COUNT, required=True, help="number of shapes")
    p.add_argument("--seed", type=SEED, default=0, help="base seed (default 0)")
    p.add_argument("--out", required=True, help="output folder (the raw data set)")
    p.add_argument(
        "--redo",
        action="store_true",
        help="rewrite shapes OUT holds from another --seed or --category (default: refuse)",
    )
    p.set_defaults(func=_synth)

    p = data_sub.add_parser(
        "prepare",
        parents=[QUIET, REGISTRATION],
        help="turn raw shape folders into a training data set",
        description=(
            "Register, featurise, bake and analyse every raw shape folder of RAW into DATASET (see docs/data.md). "
            "Parallel over shapes; a second run skips finished shapes whose files pass their checksums and redoes "
            "damaged ones; other settings than DATASET's are refused (see --redo); a shape that fails, or whose "
            "worker dies, is skipped and listed with its reason in DATASET/report.json; a kill at any moment "
            "leaves a valid data set."
        ),
    )
    p.add_argument("raw", help="raw data folder: one sub-folder per shape, one mesh file per part")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument("--out", required=True, help="data set folder")
    p.add_argument("--workers", type=bounded(int, 1, 1024), default=1, help="parallel worker processes (default 1)")
    p.add_argument("--l", type=PATCH, default=256, help="atlas patch size in texels (default 256)")
    p.add_argument(
        "--alpha-threshold",
        type=bounded(float, 0.0, 1.0),
        default=0.02,
        help="transparency distance, fraction of part diagonal",
    )
    p.add_argument(
        "--test-fraction", type=FRACTION, default=0.1, help="share of shapes in the test split (default 0.1)"
    )
    p.add_argument("--split-seed", type=SEED, default=0, help="seed of the train/test assignment (default 0)")
    p.add_argument(
        "--mirror", action="store_true", help="add a left-right mirrored copy of every training shape (NAME~mirror)"
    )
    p.add_argument(
        "--scale",
        type=_factors,
        action="append",
        metavar="SX,SY,SZ",
        help="add a copy of every training shape scaled by these factors (0.5 to 2; repeatable)",
    )
    p.add_argument(
        "--redo",
        action="store_true",
        help="rebuild every shape when DATASET was prepared with other settings (default: refuse with the differences)",
    )
    p.add_argument(
        "--shard",
        metavar="K/N",
        help="prepare only shard K of N (0 <= K < N; by a hash of the shape name) into DATASET; join with data merge",
    )
    p.set_defaults(func=_prepare)

    p = data_sub.add_parser(
        "merge",
        parents=[QUIET],
        help="join the shards of `data prepare --shard` into one data set",
        description=(
            "Join prepared data sets into DATASET: every shard K/N of one `data prepare --shard` set, or data sets "
            "without shards; they must share their settings and hold disjoint shapes. The manifest (splits, "
            "feature ranges) is the one a single `data prepare` of all the shapes writes. Shape files are checked "
            "against their checksums and hard-linked (copied across file systems); DATASET appears only when "
            "complete. See docs/data.md#preparing-on-many-machines."
        ),
    )
    p.add_argument("datasets", nargs="+", metavar="SHARD", help="prepared data set folders (e.g. OUT/shard_*)")
    p.add_argument("--out", required=True, help="data set folder to write (new or empty, see --force)")
    p.add_argument("--force", action="store_true", help="replace a data set already at --out")
    p.set_defaults(func=_merge)

    data_import.register(data_sub)

    p = data_sub.add_parser(
        "import-tmnet",
        help="import data in the authors' TM-NET layout",
        description=(
            "Import SRC/<id>/<id>_<part>.mat (fmlogdr, fms), <id>_<part>.png or _patch1..6.png and optional code.mat "
            "into a prepared data set. Their vertex order is mapped to ours by position on the grid, using their "
            "template box mesh (--template)."
        ),
    )
    p.add_argument("src", help="folder of <id> shape folders")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument(
        "--template", required=True, help="the authors' template box mesh (e.g. their box OBJ), in their vertex order"
    )
    p.add_argument("--out", required=True, help="data set folder to write")
    p.add_argument(
        "--l", type=PATCH, default=256, help="atlas patch size of the data (default 256: 1024 x 768 atlases)"
    )
    p.add_argument(
        "--redo", action="store_true", help="replace a data set at OUT imported with another --category or --l"
    )
    p.set_defaults(func=_import_tmnet)

    p = data_sub.add_parser("info", help="summarise a prepared data set")
    p.add_argument("dataset", help="data set folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_info)
