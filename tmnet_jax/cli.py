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
    from tmnet_jax.pipeline.demo import DEMO_OVERRIDES, run_demo

    summary = run_demo(args.out, config_path=args.config, overrides=DEMO_OVERRIDES + tuple(args.set or ()),
                       num_shapes=args.shapes, generate_num=args.generate, views=args.views, size=args.size,
                       progress=not args.quiet)
    steps = ", ".join(f"{k} {v / 60:.1f} min" for k, v in summary["seconds"].items())
    print(f"demo done in {summary['total_seconds'] / 60:.1f} min ({steps}): {summary['shapes']['train']} train / "
          f"{summary['shapes']['test']} test chairs; autoencoding SSIM {summary['autoencoding_ssim']:.3f}, texture PSNR "
          f"{summary['texture_psnr']:.2f} dB, texturing diversity {summary['diversity']:.3f}")
    print(f"gallery: {summary['gallery']}; numbers: {summary['eval']}; everything under {summary['out']}/")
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


def _run_config(args: argparse.Namespace):
    from tmnet_jax.train.config import load_config, override

    return override(load_config(args.config), args.set or [])


def _add_pairs_flag(p: argparse.ArgumentParser, prefix: str = "") -> None:
    p.add_argument("--independent-pairs", dest="share_mirrored", action="store_false",
                   help=f"{prefix}sample both parts of a mirror pair (left / right legs, arms) on their own, as the paper "
                        "does, instead of giving the second the first one's texture")


def _percent(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1%}"


def _print_texture_eval(result: dict) -> None:
    print(f"held-out {result['split']} ({result['parts']} parts): PSNR {result['psnr']:.2f} dB, "
          f"alpha accuracy {result['alpha_accuracy']:.2%}, holes kept {_percent(result['hole_recall'])} "
          f"(precision {_percent(result['hole_precision'])}), perplexity top {result['perplexity_top']:.1f} "
          f"({result['perplexity_top_fraction']:.0%} of codes), bottom {result['perplexity_bottom']:.1f} "
          f"({result['perplexity_bottom_fraction']:.0%}), seam {result['seam']:.4f} (input {result['seam_input']:.4f})")


def _print_stage_summary(summary: dict, workdir: str, mesh, unit: str = "") -> None:
    stage = summary["stage"]
    if summary["trained_steps"] == 0:
        print(f"{stage}: already trained to step {summary['steps']} in {Path(workdir) / stage}/")
    else:
        print(f"{stage}: trained steps {summary['resumed_from']}..{summary['checkpoint']} on {mesh.devices.size} devices "
              f"in {summary['seconds']:.1f} s; loss {summary['final'].get('loss', float('nan')):.4f}{unit}; "
              f"checkpoints in {Path(workdir) / stage / 'checkpoints'}/")


def _cmd_train_part_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.train.mesh import data_mesh
    from tmnet_jax.train.part_vae import STAGE, evaluate_part_vaes, load_part_vaes, train_part_vaes

    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    result = train_part_vaes(_run_config(args), dataset, args.workdir, groups=args.group, mesh=mesh, progress=not args.quiet)
    if jax.process_index() != 0:
        return 0
    for summary in result["groups"].values():
        _print_stage_summary(summary, args.workdir, mesh)
    for group in result["skipped"]:
        print(f"{STAGE}/{group}: no training parts in {dataset.root}; these parts are never generated", file=sys.stderr)
    if result["latents"]:
        print(f"part latents of {len(dataset.shapes)} shapes in {result['latents']}")
    if args.eval and jax.process_count() == 1 and dataset.split("test") and result["latents"]:
        ev = evaluate_part_vaes(load_part_vaes(args.workdir), dataset, "test")
        atomic_write_json(Path(args.workdir) / STAGE / "eval.json", ev)
        groups = ", ".join(f"{g} {v['vertex_error']:.2%}" for g, v in ev["groups"].items())
        print(f"held-out {ev['parts']} parts: mean vertex error {ev['vertex_error']:.2%} of the part diagonal ({groups}); "
              f"features -> vertices alone {ev['roundtrip_error']:.2%}")
    return 0


def _cmd_train_sp_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.train.mesh import data_mesh
    from tmnet_jax.train.sp_vae import STAGE, evaluate_sp_vae, load_sp_vae, structure_source, train_sp_vae

    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    summary = train_sp_vae(_run_config(args), dataset, args.workdir, mesh=mesh, progress=not args.quiet)
    if jax.process_index() != 0:
        return 0
    _print_stage_summary(summary, args.workdir, mesh)
    if args.eval and jax.process_count() == 1 and dataset.split("test"):
        from tmnet_jax.pipeline.geometry_eval import evaluate_reconstruction
        from tmnet_jax.sampling.geometry import GeometryModel

        codes = evaluate_sp_vae(load_sp_vae(args.workdir)[0], structure_source(dataset, args.workdir, "test"))
        shapes = evaluate_reconstruction(GeometryModel.load(args.workdir), dataset, args.workdir, "test", progress=not args.quiet)
        atomic_write_json(Path(args.workdir) / STAGE / "eval.json", {"codes": codes, "shapes": shapes})
        print(f"held-out {shapes['shapes']} shapes: Chamfer {shapes['chamfer']:.2%} of the diagonal, part existence "
              f"accuracy {codes['exists_accuracy']:.1%}, relations {codes['relation_accuracy']:.1%}")
    return 0


def _cmd_train_all(args: argparse.Namespace) -> int:
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.train.all import train_all
    from tmnet_jax.train.mesh import data_mesh

    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    lead = jax.process_index() == 0

    def report(stage: str, summary: dict) -> None:
        if not lead:
            return
        if stage == "part_vae":
            for group in summary["groups"].values():
                _print_stage_summary(group, args.workdir, mesh)
        elif stage == "encode":
            print(f"encode: {summary['encoded']} shapes encoded, {summary['skipped']} already there, "
                  f"{len(summary['failed'])} failed ({summary['wall_seconds']:.1f} s)")
        else:
            _print_stage_summary(summary, args.workdir, mesh)

    results = train_all(_run_config(args), dataset, args.workdir, mesh=mesh, progress=not args.quiet, vgg16=args.vgg16,
                        report=report)
    if lead:
        print(f"all stages done in {results['seconds'] / 60:.1f} min; run folder {args.workdir}/")
    return 0


def _cmd_generate(args: argparse.Namespace) -> int:
    if not args.geometry_only:
        from tmnet_jax.pipeline.generate import generate

        summary = generate(args.workdir, args.num, args.out, seed=args.seed, temperature=args.temperature,
                           vgg16=args.vgg16, views=args.views, size=args.size, share_mirrored=args.share_mirrored,
                           progress=not args.quiet)
        per_shape = sum(summary["seconds_per_shape"]) / max(len(summary["seconds_per_shape"]), 1)
        print(f"{args.num} textured shapes in {args.out}/ ({per_shape:.1f} s per shape); gallery {Path(args.out) / 'index.html'}")
        return 0
    from tmnet_jax.pipeline.generate import generate_geometry

    dataset = None
    if args.data:
        from tmnet_jax.data.dataset import Dataset

        dataset = Dataset.open(args.data)
    summary = generate_geometry(args.workdir, args.num, args.out, seed=args.seed, temperature=args.temperature,
                                mirror=args.mirror, floor=args.floor, dataset=dataset, progress=not args.quiet)
    checks = summary["checks"]
    print(f"{args.num} shapes in {args.out}/ (contact_sheet.png, summary.json): {checks['finite']} finite, "
          f"{checks['in_unit_cube']} inside the unit cube, legs on the floor in {checks['legs_on_floor']}")
    if "novelty" in summary:
        nov = summary["novelty"]
        print(f"nearest training shape (Chamfer, unit cube, {nov['points']} points): median "
              f"{nov['nearest_training']['median']:.4f}, min {nov['nearest_training']['min']:.4f}; an exact copy would "
              f"give about {nov['copy_floor']['median']:.4f}")
    return 0


def _cmd_texture(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.texture import texture_shape

    summary = texture_shape(args.workdir, args.shape, args.num, args.out, seed=args.seed, temperature=args.temperature,
                            vgg16=args.vgg16, views=args.views, size=args.size, share_mirrored=args.share_mirrored,
                            progress=not args.quiet)
    print(f"{args.num} textures of {Path(args.shape).name} in {args.out}/ (registration {summary['registration_seconds']:.1f} s, "
          f"{sum(summary['seconds_per_texture']) / args.num:.1f} s per texture); diversity (mean pairwise 1 - SSIM) "
          f"{summary['diversity_1_minus_ssim']:.3f}; gallery {Path(args.out) / 'index.html'}")
    return 0


def _cmd_interpolate(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.interpolate import interpolate_shapes

    summary = interpolate_shapes(args.workdir, args.a, args.b, args.steps, args.out, views=args.views, size=args.size,
                                 progress=not args.quiet)
    print(f"{args.steps} steps from {Path(args.a).name} to {Path(args.b).name} in {args.out}/ (strip.png, index.html); "
          f"SP-VAE latent distance {summary['latent_distance']:.2f}")
    return 0


def _cmd_eval_run(args: argparse.Namespace) -> int:
    if not (args.workdir and args.data):
        raise TmnetError("tmnet eval needs --workdir RUN and --data DATASET (or a WHAT: representation, texture-vae)")
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.pipeline.evaluate import evaluate_run

    r = evaluate_run(args.workdir, Dataset.open(args.data), args.json, views=args.views, size=args.size,
                     max_shapes=args.max_shapes, diversity_shapes=args.diversity_shapes, diversity_k=args.diversity_k,
                     generated=args.generated, vgg16=args.vgg16, progress=not args.quiet)
    nll = ", ".join(f"{k} {v['nll_bits_per_token']:.2f} (unigram {v['unigram_bits_per_token']:.2f})"
                    for k, v in r["priors"].items() if v)
    print(f"autoencoding SSIM {r['autoencoding']['ssim']:.3f} over {r['autoencoding']['shapes']} test shapes; texture PSNR "
          f"{r['texture']['psnr']:.2f} dB; prior NLL bits/token: {nll}; texturing diversity (1 - SSIM) "
          f"{r['diversity']['mean_1_minus_ssim']:.3f}; novelty: median nearest-training Chamfer "
          f"{r['novelty']['nearest_training']['median']:.4f} ({r['seconds']:.0f} s)" + (f"; report {args.json}" if args.json else ""))
    return 0


def _cmd_train_texture_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()  # before any other JAX use; a no-op unless launched multi-host
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.train.mesh import data_mesh
    from tmnet_jax.train.texture_vae import STAGE, evaluate_texture_vae, load_texture_vae, train_texture_vae

    config = _run_config(args)
    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    summary = train_texture_vae(config, dataset, args.workdir, mesh=mesh, progress=not args.quiet)
    if jax.process_index() != 0:
        return 0
    _print_stage_summary(summary, args.workdir, mesh)
    if args.eval and jax.process_count() > 1:
        print(f"multi-process run: evaluate in one process with `tmnet eval texture-vae --workdir {args.workdir} --data {args.data}`")
    elif args.eval and dataset.split("test"):
        model, _, step = load_texture_vae(args.workdir)
        result = evaluate_texture_vae(model, dataset, "test") | {"checkpoint_step": step}
        atomic_write_json(Path(args.workdir) / STAGE / "eval.json", result)
        _print_texture_eval(result)
    return 0


def _cmd_train_pixelsnail(args: argparse.Namespace) -> int:
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.train.mesh import data_mesh
    from tmnet_jax.train.pixelsnail import evaluate_prior, load_prior, prior_sources, stage_name, train_prior

    config = _run_config(args)
    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    stage = stage_name(args.level, args.part)
    summary = train_prior(config, dataset, args.workdir, args.level, args.part, encoded=args.encoded, mesh=mesh,
                          progress=not args.quiet)
    if jax.process_index() != 0:
        return 0
    _print_stage_summary(summary, args.workdir, mesh, unit=" nats/token")
    _, train, test = prior_sources(args.workdir, dataset, args.level, args.part, args.encoded, config.prior_geometry)
    if args.eval and jax.process_count() == 1 and test is not None:
        model, _, step = load_prior(args.workdir, args.level, args.part)
        result = evaluate_prior(model, train, test) | {"checkpoint_step": step}
        atomic_write_json(Path(args.workdir) / stage / "eval.json", result)
        print(f"held-out NLL {result['nll_bits_per_token']:.3f} bits/token over {result['tokens']} tokens; unigram "
              f"{result['unigram_bits_per_token']:.3f} ({result['reduction_vs_unigram']:.1%} lower)")
    return 0


def _cmd_eval_texture_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.train.texture_vae import check_dataset, evaluate_texture_vae, load_texture_vae

    dataset = Dataset.open(args.data)
    model, config, step = load_texture_vae(args.workdir)
    check_dataset(config, dataset)
    result = evaluate_texture_vae(model, dataset, args.split) | {"checkpoint_step": step}
    if args.json:
        atomic_write_json(args.json, result)
    _print_texture_eval(result)
    return 0


def _cmd_encode(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.train.encode import encode_dataset

    index = encode_dataset(args.workdir, Dataset.open(args.data), args.out, vgg16=args.vgg16, progress=not args.quiet)
    out = Path(args.out) if args.out else Path(args.workdir) / "encoded"
    print(f"index maps of {index['encoded'] + index['skipped']} shapes in {out}/ ({index['encoded']} encoded, "
          f"{index['skipped']} already there; checkpoint step {index['checkpoint_step']}; "
          f"top {'x'.join(map(str, index['top_shape']))}, bottom {'x'.join(map(str, index['bottom_shape']))} per part)")
    for item in index["failed"]:
        print(f"skipped {item['shape']}: {item['reason']}", file=sys.stderr)
    return 0


def _add_train_flags(p: argparse.ArgumentParser, example_override: str) -> None:
    p.add_argument("--config", required=True, help="run config file, e.g. configs/tiny.py")
    p.add_argument("--data", required=True, help="prepared data set folder (tmnet data prepare)")
    p.add_argument("--workdir", required=True, help="run folder (RUN)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help=f"override a config field, e.g. {example_override} (repeatable)")
    p.add_argument("--devices", type=int, help="use only the first N devices (default: all)")
    p.add_argument("--no-eval", dest="eval", action="store_false", help="skip the held-out evaluation")
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _add_result_flags(p: argparse.ArgumentParser, vgg16: bool = True, quiet: bool = True) -> None:
    """--vgg16, --views, --size (and --quiet) of the commands that write textured results."""
    if vgg16:
        p.add_argument("--vgg16", metavar="WEIGHTS.npz", help="the VGG16 weights the run was encoded with (if it was)")
    p.add_argument("--views", type=int, default=12, help="rendered views per result (default 12)")
    p.add_argument("--size", type=int, default=256, help="render size in pixels (default 256)")
    if quiet:
        p.add_argument("--quiet", action="store_true", help="no progress output")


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

    p = sub.add_parser("demo", help="the whole system on embedded data, in one command", description=(
        "Synthesize procedural textured chairs, prepare them, train every stage (the tiny config, shortened), then "
        "generate textured chairs, texture a held-out shape, interpolate two shapes, evaluate, and write a gallery "
        "(OUT/index.html). About 20 minutes on 2 CPU cores; running it again resumes."))
    p.add_argument("--out", default="demo_out", help="output folder (default demo_out)")
    p.add_argument("--config", help="run config (default: configs/tiny.py of this source tree)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field after the demo's own (repeatable)")
    p.add_argument("--shapes", type=int, default=40, help="procedural chairs to synthesize (default 40)")
    p.add_argument("--generate", type=int, default=8, help="shapes to generate (default 8)")
    _add_result_flags(p, vgg16=False)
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

    p = sub.add_parser("eval", help="evaluate a trained run (or, with WHAT, one part of the system)", description=(
        "`tmnet eval --workdir RUN --data DATASET --json OUT`: the paper's evaluation of a trained run on the data "
        "set's test split: autoencoding (12-view SSIM between input and decoded textured shapes), texture PSNR, "
        "prior NLL, diversity of shape-conditioned texturing (mean pairwise 1 - SSIM), novelty of generated shapes "
        "(nearest training shape by Chamfer on 1,024 surface points). `tmnet eval WHAT ...` evaluates one part."))
    p.add_argument("--workdir", help="run folder with every stage trained")
    p.add_argument("--data", help="prepared data set folder")
    p.add_argument("--json", help="write the report here")
    p.add_argument("--views", type=int, default=12, help="rendered views (default 12)")
    p.add_argument("--size", type=int, default=256, help="render size in pixels (default 256)")
    p.add_argument("--max-shapes", type=int, help="evaluate at most this many test shapes (default all)")
    p.add_argument("--generated", type=int, default=32, help="generated shapes for novelty (default 32)")
    p.add_argument("--diversity-shapes", type=int, default=4, help="test shapes textured for diversity (default 4)")
    p.add_argument("--diversity-k", type=int, default=4, help="textures per shape for diversity (default 4)")
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help="the VGG16 weights the run was encoded with (if it was)")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_eval_run)
    eval_sub = p.add_subparsers(dest="eval_command", metavar="WHAT", required=False)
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

    p = eval_sub.add_parser("texture-vae", help="held-out reconstruction quality of a trained TextureVAE", description=(
        "PSNR (RGB where alpha = 1), alpha accuracy, codebook perplexity per level and seam consistency of "
        "the decoded atlases of a data set split."))
    p.add_argument("--workdir", required=True, help="run folder with a trained texture_vae stage")
    p.add_argument("--data", required=True, help="prepared data set folder")
    p.add_argument("--split", default="test", help="train or test (default test)")
    p.add_argument("--json", help="write the numbers to this JSON file")
    p.set_defaults(func=_cmd_eval_texture_vae)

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

    p = sub.add_parser("train", help="train a stage of the model")
    train_sub = p.add_subparsers(dest="train_command", metavar="STAGE", required=True)
    p = train_sub.add_parser("texture-vae", help="train the TextureVAE (VQ-VAE-2) on the data set's atlases", description=(
        "Train the two-level TextureVAE on the training split's part atlases, data-parallel over all devices "
        "(or --devices N). Writes RUN/texture_vae/{config.json, metrics.jsonl, tensorboard/, checkpoints/}; "
        "running the same command again resumes from the newest checkpoint. Then evaluates the test split "
        "(RUN/texture_vae/eval.json). Multi-host: see launch/README.md."))
    _add_train_flags(p, "texture_train.steps=50")
    p.set_defaults(func=_cmd_train_texture_vae)

    p = train_sub.add_parser("all", help="train every stage in the paper's order", description=(
        "Train (or resume) every stage in the paper's order: the PartVAEs, the SP-VAE, the TextureVAE, encoding, the "
        "seed part's top and bottom priors, then the other parts' priors (conditioned on the seed texture's "
        "features). Each stage is resumable and skipped when finished, so running the command again continues a "
        "killed run. Evaluate with `tmnet eval`."))
    _add_train_flags(p, "texture_train.steps=200")
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help="seed-texture features from local VGG16 weights (see tmnet encode)")
    p.set_defaults(func=_cmd_train_all)

    p = train_sub.add_parser("part-vae", help="train the PartVAEs (one per part group) on the parts' ACAP features",
                             description=(
        "Train one PartVAE per part group (with part_vae_share, left / right and numbered copies share one: chair "
        "back, seat, legs, arms) on the training split's normalised ACAP features. Writes RUN/part_vae/<group>/ like "
        "every stage (resumes), RUN/part_vae/{normalizer.json, groups.json} and the part latents of every shape "
        "(RUN/part_vae/latents.npz, the SP-VAE's input); then reports the held-out vertex error (eval.json)."))
    p.add_argument("--group", action="append", help="train only this part group (repeatable; default all)")
    _add_train_flags(p, "part_vae_train.steps=50")
    p.set_defaults(func=_cmd_train_part_vae)

    p = train_sub.add_parser("sp-vae", help="train the SP-VAE on structure codes and part latents", description=(
        "Train the SP-VAE on the training shapes' structure codes and PartVAE latents (RUN/part_vae/latents.npz: "
        "train the PartVAEs first). Writes RUN/sp_vae/ like every stage (resumes); then decodes the held-out shapes "
        "to meshes and reports Chamfer distance and part existence accuracy (eval.json)."))
    _add_train_flags(p, "sp_vae_train.steps=50")
    p.set_defaults(func=_cmd_train_sp_vae)

    p = train_sub.add_parser("pixelsnail", help="train a PixelSNAIL prior on the encoded index maps", description=(
        "Train one conditional PixelSNAIL prior on RUN/encoded (tmnet encode): --level top (conditioned on the part's "
        "geometry, and for --part others also the seed part's texture features) or --level bottom (conditioned on "
        "the part's top map). Writes RUN/pixelsnail_<level>_<part>/ like every stage, resumes, then reports held-out "
        "negative log-likelihood in bits per token against a unigram baseline (eval.json)."))
    p.add_argument("--level", required=True, choices=("top", "bottom"), help="which index map")
    p.add_argument("--part", required=True, choices=("seed", "others"), help="the seed part or the other parts")
    p.add_argument("--encoded", help="encoded maps folder (default RUN/encoded)")
    _add_train_flags(p, "prior_top_train.steps=50")
    p.set_defaults(func=_cmd_train_pixelsnail)

    p = sub.add_parser("encode", help="index maps of every part with a trained TextureVAE", description=(
        "Encode every shape of the data set with RUN/texture_vae's newest checkpoint: writes RUN/encoded/<shape>.npz "
        "(top and bottom index maps of each part's six patches stacked vertically, pooled texture features) and "
        "RUN/encoded/index.json. A second run skips shapes encoded with the same checkpoint."))
    p.add_argument("--workdir", required=True, help="run folder with a trained texture_vae stage")
    p.add_argument("--data", required=True, help="prepared data set folder")
    p.add_argument("--out", help="output folder (default RUN/encoded)")
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help=(
        "texture features from a local VGG16 weights file (torchvision's state_dict saved as .npz; see "
        "tmnet_jax/models/vgg16.py) instead of the pooled TextureVAE features"))
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_encode)

    p = sub.add_parser("generate", help="sample new shapes from a trained run", description=(
        "Sample shapes from the SP-VAE prior and decode them with the PartVAEs: structure, parts, features -> "
        "vertices, symmetric pairs mirrored, floor parts on one floor; then the seed part's texture from its top and "
        "bottom priors, and the other parts' textures conditioned on it. Writes per shape OUT/shape_<seed>_<k>/"
        "{shape.glb, shape.obj + .mtl + RGBA PNGs, structure.json, renders/view_NN.png, views.png, preview.png}, "
        "OUT/index.html (a gallery of every result) and OUT/summary.json. With --geometry-only writes per shape "
        "OUT/shape_<seed>_<k>/{shape.obj, parts/<part>.obj, structure.json, preview.png}, OUT/contact_sheet.png and "
        "OUT/summary.json (checks; with --data also novelty against the training shapes). Sample k depends only on "
        "(seed, k)."))
    p.add_argument("--workdir", required=True, help="run folder with trained part_vae and sp_vae stages")
    p.add_argument("--num", type=int, default=16, help="number of shapes (default 16)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--temperature", type=float, default=1.0, help="scale of the SP-VAE prior draws (default 1.0)")
    p.add_argument("--geometry-only", action="store_true", help="untextured shapes (the boxes) only")
    _add_result_flags(p, quiet=False)
    p.add_argument("--data", help="geometry only: training data set, to also report novelty (nearest training shape by Chamfer)")
    p.add_argument("--no-mirror", dest="mirror", action="store_false", help="geometry only: do not make symmetric pairs exact mirrors")
    p.add_argument("--no-floor", dest="floor", action="store_false", help="geometry only: do not move floor parts to one floor level")
    _add_pairs_flag(p, "textured: ")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=_cmd_generate)

    p = sub.add_parser("texture", help="sample textures for a given untextured shape", description=(
        "Shape-conditioned texturing: convert a raw shape folder (one mesh per part, named after the category's part "
        "list) to the box representation, encode each part's geometry with its PartVAE and sample --num textures "
        "(the seed part first, the others conditioned on it). Writes OUT/<shape>_<k>/ (GLB, OBJ + MTL + RGBA PNGs, "
        "12 views), OUT/index.html and OUT/summary.json (timings, diversity as mean pairwise 1 - SSIM)."))
    p.add_argument("--workdir", required=True, help="run folder with every stage trained (tmnet train all)")
    p.add_argument("--shape", required=True, help="raw shape folder of the run's category")
    p.add_argument("--num", type=int, default=4, help="number of textures (default 4)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--temperature", type=float, default=1.0, help="sampling temperature of the priors (default 1.0)")
    _add_result_flags(p)
    _add_pairs_flag(p)
    p.set_defaults(func=_cmd_texture)

    p = sub.add_parser("interpolate", help="textured shapes between two prepared shapes", description=(
        "Interpolate two prepared shapes (DATASET/shapes/<name> folders): geometry in the SP-VAE latent space, "
        "textures in the TextureVAE's continuous z_e maps (quantised, then decoded). Writes OUT/step_<k>/ (GLB, OBJ, "
        "views), OUT/strip.png, OUT/index.html and OUT/summary.json."))
    p.add_argument("--workdir", required=True, help="run folder with the PartVAE, SP-VAE and TextureVAE stages trained")
    p.add_argument("--a", required=True, help="first prepared shape folder (t = 0)")
    p.add_argument("--b", required=True, help="second prepared shape folder (t = 1)")
    p.add_argument("--steps", type=int, default=5, help="number of shapes including both ends (default 5)")
    p.add_argument("--out", required=True, help="output folder")
    _add_result_flags(p, vgg16=False)
    p.set_defaults(func=_cmd_interpolate)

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
