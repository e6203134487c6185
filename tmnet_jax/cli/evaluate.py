"""`tmnet eval`: the paper's evaluation of a trained run, and `tmnet eval representation | texture-vae`."""

from __future__ import annotations

import argparse
import sys

from tmnet_jax.cli.common import (
    COUNT,
    JSON_FILE,
    PATCH,
    QUIET,
    REGISTRATION,
    SIZE,
    SPLIT,
    VGG16,
    VIEWS,
    bounded,
    registration_config,
    split_config,
)
from tmnet_jax.errors import TmnetError


def _eval_run(args: argparse.Namespace) -> int:
    if not (args.workdir and args.data):
        raise TmnetError("tmnet eval needs --workdir RUN and --data DATASET (or a WHAT: representation, texture-vae)")
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.pipeline.evaluate import evaluate_run

    r = evaluate_run(
        args.workdir,
        Dataset.open(args.data),
        args.json,
        views=args.views,
        size=args.size,
        max_shapes=args.max_shapes,
        diversity_shapes=args.diversity_shapes,
        diversity_k=args.diversity_k,
        lpips=args.lpips,
        generated=args.generated,
        vgg16=args.vgg16,
        progress=not args.quiet,
    )
    nll = ", ".join(
        f"{k} {v['nll_bits_per_token']:.2f} (unigram {v['unigram_bits_per_token']:.2f})"
        for k, v in r["priors"].items()
        if v
    )
    print(
        f"autoencoding SSIM {r['autoencoding']['ssim']:.3f} over {r['autoencoding']['shapes']} test shapes; texture "
        "PSNR "
        f"{r['texture']['psnr']:.2f} dB; prior NLL bits/token: {nll}; texturing diversity (1 - SSIM) "
        f"{r['diversity']['mean_1_minus_ssim']:.3f}"
        + (f", LPIPS {r['diversity']['lpips']:.3f}" if r["diversity"]["lpips"] is not None else "")
        + "; novelty: median nearest-training Chamfer "
        f"{r['novelty']['nearest_training']['median']:.4f} ({r['seconds']:.0f} s)"
        + (f"; report {args.json}" if args.json else "")
    )
    return 0


def _eval_representation(args: argparse.Namespace) -> int:
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category
    from tmnet_jax.pipeline.fidelity import RepresentationConfig, evaluate_representation

    get_category(args.category)
    config = RepresentationConfig(
        category=args.category,
        registration=registration_config(args),
        bake=BakeConfig(l=args.l, alpha_threshold=args.alpha_threshold),
        split=split_config(args),
        views=args.views,
        size=args.size,
    )
    report = evaluate_representation(args.path, config, json_out=args.json, out_dir=args.out, progress=not args.quiet)
    for shape in report["shapes"]:
        print(
            f"{shape['name']}: SSIM {shape['ssim']:.4f}, seam {shape['seam']:.4f}, Chamfer {shape['chamfer']:.4%}, "
            f"{shape['num_parts']} parts"
        )
    for item in report["failed"]:
        print(f"tmnet: skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(
        f"mean SSIM {report['mean_ssim']:.4f} over {report['num_shapes']} shapes; {len(report['failed'])} skipped; "
        f"JSON in {args.json}"
    )
    return 0 if report["shapes"] or not report["failed"] else 1


def _eval_texture_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.pipeline.stage_eval import evaluate_texture_vae
    from tmnet_jax.pipeline.stages import texture_vae_line
    from tmnet_jax.runs.config import check_dataset
    from tmnet_jax.runs.restore import load_texture_vae

    dataset = Dataset.open(args.data)
    model, config, step = load_texture_vae(args.workdir)
    check_dataset(config, dataset)
    result = evaluate_texture_vae(model, dataset, args.split) | {"checkpoint_step": step}
    if args.json:
        atomic_write_json(args.json, result)
    print(texture_vae_line(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "eval",
        parents=[QUIET, VGG16],
        help="evaluate a trained run (or, with WHAT, one part of the system)",
        description=(
            "`tmnet eval --workdir RUN --data DATASET --json OUT`: the paper's evaluation of a trained run on the data "
            "set's test split: autoencoding (12-view SSIM between input and decoded textured shapes), texture PSNR, "
            "prior NLL, diversity of shape-conditioned texturing (mean pairwise 1 - SSIM), novelty of generated shapes "
            "(nearest training shape by Chamfer on 1,024 surface points). `tmnet eval WHAT ...` evaluates one part."
        ),
    )
    p.add_argument("--workdir", help="run folder with every stage trained")
    p.add_argument("--data", help="prepared data set folder")
    p.add_argument("--json", type=JSON_FILE, help="write the report here")
    p.add_argument("--views", type=VIEWS, default=12, help="rendered views (default 12)")
    p.add_argument("--size", type=SIZE, default=256, help="render size in pixels (default 256)")
    p.add_argument("--max-shapes", type=COUNT, help="evaluate at most this many test shapes (default all)")
    p.add_argument("--generated", type=COUNT, default=32, help="generated shapes for novelty (default 32)")
    p.add_argument("--diversity-shapes", type=COUNT, default=4, help="test shapes textured for diversity (default 4)")
    p.add_argument(
        "--lpips",
        metavar="WEIGHTS.npz",
        help="LPIPS weights (VGG16 + v0.1 heads, docs/evaluation.md): diversity then reports LPIPS too",
    )
    p.add_argument(
        "--diversity-k", type=bounded(int, 2, 1000), default=4, help="textures per shape for diversity (default 4)"
    )
    p.set_defaults(func=_eval_run)
    eval_sub = p.add_subparsers(dest="eval_command", metavar="WHAT", required=False)

    p = eval_sub.add_parser(
        "representation",
        parents=[QUIET, SPLIT, REGISTRATION],
        help="fidelity of the textured box representation",
        description=(
            "For a shape (mesh file or folder) or a folder of shapes: register a box to every part, bake its RGBA "
            "atlas, render input and boxes from the same viewpoints and report SSIM (representation fidelity), seam "
            "consistency and registration Chamfer. Shapes that fail are skipped and listed."
        ),
    )
    p.add_argument("path", help="shape, or folder of shapes")
    p.add_argument("--json", required=True, type=JSON_FILE, help="write the report here")
    p.add_argument("--out", help="also write each shape's boxes (GLB, OBJ) and contact sheets here")
    p.add_argument("--category", default="chair", help="whose template box grid to use (default chair)")
    p.add_argument("--views", type=VIEWS, default=12, help="viewpoints (default 12)")
    p.add_argument("--size", type=SIZE, default=256, help="render size (default 256)")
    p.add_argument("--l", type=PATCH, default=256, help="atlas patch size in texels (default 256)")
    p.add_argument(
        "--alpha-threshold",
        type=bounded(float, 0.0, 1.0),
        default=0.02,
        help="texels farther than this fraction of the part diagonal from its surface are transparent",
    )
    p.set_defaults(func=_eval_representation)

    p = eval_sub.add_parser(
        "texture-vae",
        help="held-out reconstruction quality of a trained TextureVAE",
        description=(
            "PSNR (RGB where alpha = 1), alpha accuracy, codebook perplexity per level and seam consistency of "
            "the decoded atlases of a data set split."
        ),
    )
    p.add_argument("--workdir", required=True, help="run folder with a trained texture_vae stage")
    p.add_argument("--data", required=True, help="prepared data set folder")
    p.add_argument("--split", default="test", help="train or test (default test)")
    p.add_argument("--json", type=JSON_FILE, help="write the numbers to this JSON file")
    p.set_defaults(func=_eval_texture_vae)
