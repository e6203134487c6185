"""The `tmnet` command: a thin layer over the pipeline functions.

Errors on bad input (tmnet_jax.errors.TmnetError) are printed as one line,
without a traceback, and exit with status 2.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

from tmnet_jax import __version__
from tmnet_jax.errors import TmnetError


def _cmd_demo(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.demo import run_demo

    summary = run_demo(args.out, progress=not args.quiet)
    print(
        f"textured box representations of {len(summary['shapes'])} built-in shapes written to {summary['out']}/ "
        f"(12-view SSIM {summary['mean_ssim']:.4f}, mean Chamfer {summary['mean_chamfer']:.4%} of part diagonal, "
        f"mean feature round-trip error {summary['mean_roundtrip_error']:.2e}, "
        f"{summary['total_seconds']:.1f} s); numbers in {Path(summary['out']) / 'summary.json'}"
    )
    if summary["dataset"]:
        info = summary["dataset"]["info"]
        print(f"procedural chairs in {summary['out']}/raw_chairs/, prepared data set in {info['root']}/ "
              f"({info['shapes']} shapes: {info['train']} train, {info['test']} test)")
    return 0


def _registration_config(args: argparse.Namespace):
    from tmnet_jax.geometry.registration import RegistrationConfig

    return RegistrationConfig(
        iterations=args.iterations, oriented=args.oriented, w_coverage=0.0 if args.authors_energy else RegistrationConfig.w_coverage
    )


def _cmd_represent(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.pipeline.represent import represent_folders

    get_category(args.category)
    report = represent_folders([Path(f) for f in args.shapes], args.category, Path(args.out), _registration_config(args), progress=not args.quiet)
    for item in report.done:
        print(f"{item['name']}: {item['num_parts']} parts, mean Chamfer {item['mean_chamfer']:.4%}")
    for item in report.failed:
        print(f"skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(f"{len(report.done)} shapes written to {args.out}/, {len(report.failed)} skipped; report in {Path(args.out) / 'report.json'}")
    return 0 if report.done or not report.failed else 1


def _cmd_register(args: argparse.Namespace) -> int:
    import numpy as np

    from tmnet_jax.geometry.box import template_box
    from tmnet_jax.geometry.mesh_io import load_mesh, save_mesh
    from tmnet_jax.geometry.shape import register_part
    from tmnet_jax.fileio import atomic_write_json

    box = template_box(args.category)
    mesh = load_mesh(args.mesh)
    part = register_part(Path(args.mesh).stem, mesh, box, _registration_config(args))
    out = Path(args.out)
    save_mesh(out, part.vertices, np.asarray(box.faces))
    stats = {
        "mesh": str(args.mesh),
        "box": str(out),
        "chamfer": part.chamfer.symmetric,
        "chamfer_box_to_part": part.chamfer.a_to_b,
        "chamfer_part_to_box": part.chamfer.b_to_a,
        "roundtrip_error": part.roundtrip_error,
        "seconds": part.seconds,
    }
    if args.json:
        atomic_write_json(args.json, stats)
    print(json.dumps(stats, indent=2))
    return 0


def _split_config(args: argparse.Namespace):
    from tmnet_jax.geometry.parts import SplitConfig

    return SplitConfig(mode=args.parts, max_parts=args.max_parts)


def _cmd_render(args: argparse.Namespace) -> int:
    from tmnet_jax.data.shapes import load_textured_shape
    from tmnet_jax.geometry.render import contact_sheet, render_views, save_png

    parts = load_textured_shape(Path(args.path), _split_config(args))
    meshes = list(parts.values())
    if args.color_parts:
        from tmnet_jax.pipeline.labels import label_meshes

        meshes = label_meshes(parts)
    images = render_views(meshes, views=args.views, size=args.size)
    out = Path(args.out)
    for k, image in enumerate(images):
        save_png(out / f"view_{k:02d}.png", image)
    save_png(out / "contact_sheet.png", contact_sheet(images, columns=min(6, len(images))))
    print(f"{len(images)} views of {args.path} ({len(parts)} parts) written to {out}/ (contact_sheet.png)")
    return 0


def _cmd_eval_representation(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.pipeline.fidelity import RepresentationConfig, evaluate_representation

    get_category(args.category)
    config = RepresentationConfig(
        category=args.category,
        registration=_registration_config(args),
        bake=BakeConfig(l=args.l, alpha_threshold=args.alpha_threshold),
        split=_split_config(args),
        views=args.views,
        size=args.size,
    )
    report = evaluate_representation(args.path, config, json_out=args.json, out_dir=args.out, progress=not args.quiet)
    for shape in report["shapes"]:
        print(f"{shape['name']}: SSIM {shape['ssim']:.4f}, seam {shape['seam']:.4f}, Chamfer {shape['chamfer']:.4%}, {shape['num_parts']} parts")
    for item in report["failed"]:
        print(f"skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(f"mean SSIM {report['mean_ssim']:.4f} over {report['num_shapes']} shapes; {len(report['failed'])} skipped; JSON in {args.json}")
    return 0 if report["shapes"] or not report["failed"] else 1


def _add_split_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--parts", choices=["components", "groups"], default="components",
                   help="how a single mesh file becomes parts (default: connected components)")
    p.add_argument("--max-parts", type=int, default=16, help="merge the smallest pieces beyond this many parts (default 16)")


def _cmd_data_synth(args: argparse.Namespace) -> int:
    from tmnet_jax.data.synth import synthesize
    from tmnet_jax.progress import Progress

    if args.num < 1:
        raise TmnetError(f"--num must be at least 1, got {args.num}")
    bar = Progress(args.num, f"synth {args.category}", enabled=not args.quiet)
    written = synthesize(args.category, args.num, args.seed, args.out, progress=lambda name: bar.update(shape=name))
    bar.close()
    print(f"{len(written)} procedural {args.category}s (seed {args.seed}) in {args.out}/")
    return 0


def _cmd_data_prepare(args: argparse.Namespace) -> int:
    from tmnet_jax.data.prepare import PrepareConfig, prepare, raw_shapes
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.progress import Progress

    get_category(args.category)
    if args.workers < 1:
        raise TmnetError(f"--workers must be at least 1, got {args.workers}")
    config = PrepareConfig(
        category=args.category, test_fraction=args.test_fraction, split_seed=args.split_seed,
        registration=_registration_config(args), bake=BakeConfig(l=args.l, alpha_threshold=args.alpha_threshold),
    )
    total = len(raw_shapes(Path(args.raw)))
    bar = Progress(total, "prepare", enabled=not args.quiet)
    def progress(name, reason):
        bar.update(shape=name)
        if reason is not None:
            print(f"tmnet: skipped {name}: {reason}", file=sys.stderr)

    result = prepare(args.raw, args.out, config, workers=args.workers, progress=progress)
    bar.close()
    print(
        f"{result['done']} shapes in {args.out}/ ({result['new']} new, {result['skipped']} already done, "
        f"{len(result['failed'])} failed, {result['seconds']:.1f} s); failures in {Path(args.out) / 'report.json'}"
    )
    return 0 if result["done"] else 1


def _cmd_data_import_tmnet(args: argparse.Namespace) -> int:
    from tmnet_jax.data.tmnet_layout import import_tmnet, read_template_vertices
    from tmnet_jax.geometry.categories import get_category

    get_category(args.category)
    result = import_tmnet(args.src, args.category, read_template_vertices(args.template), args.out, l=args.l)
    for item in result["failed"]:
        print(f"tmnet: skipped {item['name']}: {item['reason']}", file=sys.stderr)
    print(f"{result['done']} shapes imported into {args.out}/, {len(result['failed'])} skipped (listed in report.json)")
    return 0 if result["done"] else 1


def _cmd_data_info(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset

    info = Dataset.open(args.dataset).info()
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"{info['root']}: {info['category']} data set, format {info['format_version']}, atlas l = {info['l']}, "
          f"{info['template_vertices']}-vertex boxes")
    print(f"  {info['shapes']} shapes: {info['train']} train, {info['test']} test; {info['failed']} failed in report.json")
    print("  parts present: " + ", ".join(f"{k} {v}" for k, v in info["part_counts"].items()))
    r = info["ranges"]
    print(f"  feature ranges (train): log R [{r['rot_min']:.4f}, {r['rot_max']:.4f}], S [{r['scale_min']:.4f}, {r['scale_max']:.4f}]")
    return 0


def _cmd_data_import_sh3f(args: argparse.Namespace) -> int:
    from tmnet_jax.data.sh3f_import import import_sh3f

    total = 0
    for library in args.libraries:
        report = import_sh3f(library, args.category, args.out)
        total += len(report["imported"])
        for item in report["skipped"]:
            print(f"tmnet: skipped {Path(library).name} #{item['index']} {item['name']!r}: {item['reason']}", file=sys.stderr)
        print(f"{Path(library).name}: {len(report['imported'])} {args.category}s imported, {len(report['skipped'])} skipped")
    print(f"{total} {args.category}s in {args.out}/ (names, creators and licenses in each folder's source.json)")
    return 0


def _cmd_categories(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.box import template_box
    from tmnet_jax.geometry.categories import CATEGORIES

    for cat in CATEGORIES.values():
        box = template_box(cat.name)
        print(
            f"{cat.name}: grid {'x'.join(map(str, cat.grid))}, {len(box.vertices)} vertices, {len(box.faces)} triangles, "
            f"{cat.channels} channels, structure code {cat.structure_size}; parts (seed first): {', '.join(cat.parts)}"
        )
    return 0


def _add_registration_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--oriented", action="store_true", help="start from an oriented instead of an axis-aligned box")
    p.add_argument("--iterations", type=int, default=40, help="registration iterations (default 40)")
    p.add_argument(
        "--authors-energy", action="store_true", help="use exactly the authors' energy (no target-to-box coverage term)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tmnet", description="TM-NET textured mesh generation in JAX.")
    parser.add_argument("--version", action="version", version=f"tmnet-jax {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser("demo", help="run the main job on the embedded default data", description=(
        "Build the textured box representation of the built-in shapes (registration, features, structure codes, "
        "baked RGBA atlases), export GLB and OBJ, render 12 views and write the numbers; then synthesize procedural "
        "chairs and prepare them into a training data set."))
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("represent", help="box representation of raw shape folders", description=(
        "Register every part of each raw shape folder (one mesh file per part, named by the category's part list), "
        "compute ACAP features and structure codes, and write them under OUT/<shape>/. A shape that fails is "
        "skipped and listed in OUT/report.json."))
    p.add_argument("shapes", nargs="+", help="raw shape folders")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    _add_registration_flags(p)
    p.set_defaults(func=_cmd_represent)

    p = sub.add_parser("register", help="register the template box to one part mesh", description=(
        "Fit and non-rigidly register the category's template box to MESH; write the registered box mesh and print "
        "its fit (Chamfer relative to the part's diagonal), feature round-trip error and timings."))
    p.add_argument("mesh", help="part mesh file (OBJ, PLY, GLB, OFF, STL ...)")
    p.add_argument("--category", default="chair", help="chair, table, car or plane (default chair)")
    p.add_argument("--out", required=True, help="registered box mesh to write (suffix picks the format)")
    p.add_argument("--json", help="also write the numbers to this JSON file")
    _add_registration_flags(p)
    p.set_defaults(func=_cmd_register)

    p = sub.add_parser("render", help="render a mesh or shape from the evaluation viewpoints", description=(
        "Ray-trace a mesh file or shape folder (one mesh per part, or one mesh whose components are the parts) "
        "from VIEWS viewpoints around it, normalised to the unit cube, with alpha transparency; writes "
        "view_NN.png and contact_sheet.png."))
    p.add_argument("path", help="mesh file or shape folder")
    p.add_argument("--views", type=int, default=12, help="number of viewpoints (12: evaluation protocol; 6: generation figure)")
    p.add_argument("--size", type=int, default=256, help="image width and height in pixels (default 256)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--color-parts", action="store_true", help="flat colors by part name instead of textures (label check)")
    _add_split_flags(p)
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("eval", help="evaluation commands")
    eval_sub = p.add_subparsers(dest="eval_command", metavar="WHAT", required=True)
    p = eval_sub.add_parser("representation", help="fidelity of the textured box representation", description=(
        "For a shape (mesh file or folder) or a folder of shapes: register a box to every part, bake its RGBA "
        "atlas, render input and boxes from the same viewpoints and report SSIM (representation fidelity), seam "
        "consistency and registration Chamfer. Shapes that fail are skipped and listed."))
    p.add_argument("path", help="shape, or folder of shapes")
    p.add_argument("--json", required=True, help="write the report here")
    p.add_argument("--out", help="also write each shape's boxes (GLB, OBJ) and contact sheets here")
    p.add_argument("--category", default="chair", help="whose template box grid to use (default chair)")
    p.add_argument("--views", type=int, default=12, help="viewpoints (default 12)")
    p.add_argument("--size", type=int, default=256, help="render size (default 256)")
    p.add_argument("--l", type=int, default=256, help="atlas patch size in texels (default 256)")
    p.add_argument("--alpha-threshold", type=float, default=0.02,
                   help="texels farther than this fraction of the part diagonal from its surface are transparent")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    _add_split_flags(p)
    _add_registration_flags(p)
    p.set_defaults(func=_cmd_eval_representation)

    p = sub.add_parser("data", help="data set commands")
    data_sub = p.add_subparsers(dest="data_command", metavar="WHAT", required=True)
    p = data_sub.add_parser("synth", help="write a procedural textured furniture data set", description=(
        "Write NUM procedural textured chairs or tables as raw shape folders (one OBJ + MTL + PNG per part, and "
        "shape.json) under OUT. Deterministic per seed; shapes already in OUT are kept, so an interrupted run resumes."))
    p.add_argument("--category", choices=["chair", "table"], required=True)
    p.add_argument("--num", type=int, required=True, help="number of shapes")
    p.add_argument("--seed", type=int, default=0, help="base seed (default 0)")
    p.add_argument("--out", required=True, help="output folder (the raw data set)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_data_synth)

    p = data_sub.add_parser("prepare", help="turn raw shape folders into a training data set", description=(
        "Register, featurise, bake and analyse every raw shape folder of RAW into DATASET (see README: data set "
        "format). Parallel over shapes; a second run skips finished shapes; a shape that fails is skipped and "
        "listed with its reason in DATASET/report.json; a kill at any moment leaves a valid data set."))
    p.add_argument("raw", help="raw data folder: one sub-folder per shape, one mesh file per part")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument("--out", required=True, help="data set folder")
    p.add_argument("--workers", type=int, default=1, help="parallel worker processes (default 1)")
    p.add_argument("--l", type=int, default=256, help="atlas patch size in texels (default 256)")
    p.add_argument("--alpha-threshold", type=float, default=0.02, help="transparency distance, fraction of part diagonal")
    p.add_argument("--test-fraction", type=float, default=0.1, help="share of shapes in the test split (default 0.1)")
    p.add_argument("--split-seed", type=int, default=0, help="seed of the train/test assignment (default 0)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    _add_registration_flags(p)
    p.set_defaults(func=_cmd_data_prepare)

    p = data_sub.add_parser("import-sh3f", help="import chairs or tables from Sweet Home 3D libraries", description=(
        "Select a category's models from .sh3f furniture libraries, split each into pieces and name them by "
        "geometric rules (seat, back, legs, arms; surface, legs), and write raw shape folders with each model's "
        "name, creator and license. Archive entries with absolute paths or '..' are refused."))
    p.add_argument("libraries", nargs="+", help=".sh3f library files")
    p.add_argument("--category", choices=["chair", "table"], required=True)
    p.add_argument("--out", required=True, help="raw data folder to write")
    p.set_defaults(func=_cmd_data_import_sh3f)

    p = data_sub.add_parser("import-tmnet", help="import data in the authors' TM-NET layout", description=(
        "Import SRC/<id>/<id>_<part>.mat (fmlogdr, fms), <id>_<part>.png or _patch1..6.png and optional code.mat "
        "into a prepared data set. Their vertex order is mapped to ours by position on the grid, using their "
        "template box mesh (--template)."))
    p.add_argument("src", help="folder of <id> shape folders")
    p.add_argument("--category", required=True, help="chair, table, car or plane")
    p.add_argument("--template", required=True, help="the authors' template box mesh (e.g. their box OBJ), in their vertex order")
    p.add_argument("--out", required=True, help="data set folder to write")
    p.add_argument("--l", type=int, default=256, help="atlas patch size of the data (default 256: 1024 x 768 atlases)")
    p.set_defaults(func=_cmd_data_import_tmnet)

    p = data_sub.add_parser("info", help="summarise a prepared data set")
    p.add_argument("dataset", help="data set folder")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=_cmd_data_info)

    p = sub.add_parser("categories", help="list categories, their part lists and box grids")
    p.set_defaults(func=_cmd_categories)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"tmnet: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    warnings.formatwarning = _one_line_warning
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except TmnetError as exc:
        print(f"tmnet: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tmnet: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
