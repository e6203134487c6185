"""`tmnet data ...`: synthesize, prepare, import and summarise data sets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tmnet_jax.cli.common import COUNT, FRACTION, PATCH, QUIET, REGISTRATION, SEED, bounded, registration_config


def _synth(args: argparse.Namespace) -> int:
    from tmnet_jax.data.synth import synthesize
    from tmnet_jax.progress import Progress

    bar = Progress(args.num, f"synth {args.category}", enabled=not args.quiet)
    written = synthesize(
        args.category, args.num, args.seed, args.out, progress=lambda name: bar.update(shape=name), redo=args.redo
    )
    bar.close()
    print(f"{len(written)} procedural {args.category}s (seed {args.seed}) in {args.out}/")
    return 0


def _prepare(args: argparse.Namespace) -> int:
    from tmnet_jax.data.prepare import PrepareConfig, prepare, raw_shapes
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.progress import Progress

    get_category(args.category)
    config = PrepareConfig(
        category=args.category,
        test_fraction=args.test_fraction,
        split_seed=args.split_seed,
        registration=registration_config(args),
        bake=BakeConfig(l=args.l, alpha_threshold=args.alpha_threshold),
    )
    total = len(raw_shapes(Path(args.raw)))
    bar = Progress(total, "prepare", enabled=not args.quiet)

    def progress(name, reason):
        bar.update(shape=name)
        if reason is not None:
            print(f"tmnet: skipped {name}: {reason}", file=sys.stderr)

    result = prepare(args.raw, args.out, config, workers=args.workers, progress=progress, redo=args.redo)
    bar.close()
    for name, why in result["redone"].items():
        print(f"tmnet: redid {name}: {why}", file=sys.stderr)
    print(
        f"{result['done']} shapes in {args.out}/ ({result['new']} new of which {len(result['redone'])} redone, "
        f"{result['skipped']} already done, {len(result['failed'])} failed, {result['seconds']:.1f} s); failures in "
        f"{Path(args.out) / 'report.json'}"
    )
    return 0 if result["done"] else 1


def _import_sh3f(args: argparse.Namespace) -> int:
    from tmnet_jax.data.sh3f import ArchiveLimits, MiB
    from tmnet_jax.data.sh3f_import import import_sh3f
    from tmnet_jax.errors import TmnetError

    limits = ArchiveLimits(
        max_entry_bytes=int(args.max_entry_mb * MiB),
        max_model_bytes=int(args.max_model_mb * MiB),
        max_library_bytes=int(args.max_total_mb * MiB),
        max_ratio=args.max_ratio,
    )
    total, bad_libraries = 0, 0
    for library in args.libraries:
        try:
            report = import_sh3f(library, args.category, args.out, limits=limits)
        except TmnetError as exc:  # an unreadable library is skipped; its report still says why
            bad_libraries += 1
            reason = str(exc).removeprefix(f"{library}: ")
            print(f"tmnet: skipped {library}: {reason}", file=sys.stderr)
            continue
        total += len(report["imported"])
        for item in report["skipped"]:
            print(
                f"tmnet: skipped {Path(library).name} #{item['index']} {item['name']!r}: {item['reason']}",
                file=sys.stderr,
            )
        print(
            f"{Path(library).name}: {len(report['imported'])} {args.category}s imported, {len(report['skipped'])} "
            "skipped"
        )
    skipped_libraries = f"; {bad_libraries} unreadable libraries skipped" if bad_libraries else ""
    print(
        f"{total} {args.category}s in {args.out}/ (names, creators and licenses in each folder's source.json)"
        f"{skipped_libraries}"
    )
    # bad input only when nothing came of it: some library was unreadable and no model was imported
    return 2 if bad_libraries and not total else 0


def _import_tmnet(args: argparse.Namespace) -> int:
    from tmnet_jax.data.tmnet_layout import import_tmnet, read_template_vertices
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
        "--redo",
        action="store_true",
        help="rebuild every shape when DATASET was prepared with other settings (default: refuse with the differences)",
    )
    p.set_defaults(func=_prepare)

    p = data_sub.add_parser(
        "import-sh3f",
        help="import chairs or tables from Sweet Home 3D libraries",
        description=(
            "Select a category's models from .sh3f furniture libraries, split each into pieces and name them by "
            "geometric rules (seat, back, legs, arms; surface, legs), and write raw shape folders with each model's "
            "name, creator and license. Archive entries with absolute paths or '..' are refused, and so are "
            "archives that expand past the caps below (zip bombs). A bad model is skipped with its reason, an "
            "unreadable library is skipped and the next one read; the exit status is 2 only when some library was "
            "unreadable and nothing was imported."
        ),
    )
    p.add_argument("libraries", nargs="+", help=".sh3f library files")
    p.add_argument("--category", choices=["chair", "table", "car", "plane"], required=True)
    p.add_argument("--out", required=True, help="raw data folder to write")
    megabytes = bounded(float, 0.001, 1 << 20)  # up to 1 TiB
    p.add_argument(
        "--max-entry-mb", type=megabytes, default=512, help="cap on one archive entry, uncompressed (default 512 MiB)"
    )
    p.add_argument(
        "--max-model-mb", type=megabytes, default=1024, help="cap on what one model extracts (default 1024 MiB)"
    )
    p.add_argument(
        "--max-total-mb",
        type=megabytes,
        default=2048,
        help="cap on what one library extracts in all (default 2048 MiB)",
    )
    p.add_argument(
        "--max-ratio",
        type=bounded(float, 1.0, 1e6),
        default=200,
        help="cap on an entry's compression ratio, for entries of 1 MiB or more (default 200)",
    )
    p.set_defaults(func=_import_sh3f)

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
