"""`tmnet data import-mesh` and `tmnet data import-sh3f`: real chairs and tables as raw shape folders."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tmnet_jax.cli.common import bounded

# The same names as tmnet_jax.data.importers.mesh_import.UP_AXES / FRONT_AXES (not imported here: the parser
# loads no NumPy).
UP_AXES = ("y", "z", "-z", "x", "-x", "-y")
FRONT_AXES = ("+z", "-z", "+x", "-x", "+y", "-y")


def _corrections(args: argparse.Namespace):
    from tmnet_jax.data.importers.mesh_import import read_corrections

    return read_corrections(args.labels_from, args.category) if args.labels_from else None


def _summary(args: argparse.Namespace, total: int) -> None:
    review = f"; review page: {Path(args.out) / 'review.html'}" if args.review else ""
    print(f"{total} {args.category}s in {args.out}/ (sources in each folder's source.json){review}")


def _import_mesh(args: argparse.Namespace) -> int:
    from tmnet_jax.data.importers.mesh_import import import_meshes, mesh_inputs
    from tmnet_jax.progress import Progress

    corrections = _corrections(args)  # a bad labels file stops before any work
    total = len(mesh_inputs(args.paths))
    with Progress(total, "import-mesh", enabled=not args.quiet) as bar:
        report = import_meshes(
            args.paths,
            args.category,
            args.out,
            corrections=corrections,
            height_m=args.height,
            up=args.up,
            front=args.front,
            progress=lambda name: bar.update(shape=name),
            review=args.review,
        )
    for item in report["skipped"]:
        print(f"tmnet: skipped {item['file']}: {item['reason']}", file=sys.stderr)
    _summary(args, len(report["imported"]))
    print(f"{len(report['skipped'])} skipped, listed in {Path(args.out) / f'import_mesh_{args.category}.json'}")
    return 2 if total and not report["imported"] else 0


def _import_sh3f(args: argparse.Namespace) -> int:
    from tmnet_jax.data.importers.sh3f import ArchiveLimits, MiB
    from tmnet_jax.data.importers.sh3f_import import import_sh3f
    from tmnet_jax.errors import TmnetError

    limits = ArchiveLimits(
        max_entry_bytes=int(args.max_entry_mb * MiB),
        max_model_bytes=int(args.max_model_mb * MiB),
        max_library_bytes=int(args.max_total_mb * MiB),
        max_ratio=args.max_ratio,
    )
    corrections = _corrections(args)
    total, bad_libraries = 0, 0
    for library in args.libraries:
        try:
            report = import_sh3f(
                library, args.category, args.out, limits=limits, corrections=corrections, review=args.review
            )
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
    if bad_libraries:
        print(f"tmnet: {bad_libraries} unreadable libraries skipped", file=sys.stderr)
    _summary(args, total)
    # bad input only when nothing came of it: some library was unreadable and no model was imported
    return 2 if bad_libraries and not total else 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--category", choices=["chair", "table"], required=True)
    p.add_argument("--out", required=True, help="raw data folder to write (shape folders are replaced)")
    p.add_argument(
        "--labels-from",
        metavar="LABELS.json",
        help='corrections that win over the rules: {shape: {pNN or group: part} or "skip"} (docs/data.md)',
    )
    p.add_argument(
        "--review", action="store_true", help="also write OUT/review.html: every shape with its parts coloured"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def register(data_sub) -> None:
    """Add the import-mesh and import-sh3f commands to `tmnet data`."""
    p = data_sub.add_parser(
        "import-mesh",
        help="import chairs or tables from any mesh files (OBJ, GLB, glTF, PLY, ...)",
        description=(
            "Import every mesh file given, or found under a folder given, as one model: bring it to metres (y up, "
            "+z front, standing on y = 0), cut pieces that hold several parts, name the parts by geometric rules "
            "(seat, back, legs, arms; surface, legs) and write raw shape folders. A file that cannot be read or "
            "labelled is skipped with its reason; the exit status is 2 only when nothing was imported."
        ),
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="mesh files, or folders searched for them")
    _common(p)
    p.add_argument(
        "--height",
        type=bounded(float, 1e-3, 1e3),
        help="every model's height in metres (default: 0.9 for chairs, 0.75 for tables)",
    )
    p.add_argument("--up", choices=UP_AXES, default="y", help="the files' up axis (default y)")
    p.add_argument("--front", choices=FRONT_AXES, default="+z", help="the files' front axis (default +z)")
    p.set_defaults(func=_import_mesh)

    p = data_sub.add_parser(
        "import-sh3f",
        help="import chairs or tables from Sweet Home 3D libraries",
        description=(
            "Select a category's models from .sh3f furniture libraries, cut and name their parts as import-mesh "
            "does, and write raw shape folders with each model's name, creator and license. Archive entries with "
            "absolute paths or '..' are refused, and so are archives that expand past the caps below (zip bombs). "
            "A bad model is skipped with its reason, an unreadable library is skipped and the next one read; the "
            "exit status is 2 only when some library was unreadable and nothing was imported."
        ),
    )
    p.add_argument("libraries", nargs="+", help=".sh3f library files")
    _common(p)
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
