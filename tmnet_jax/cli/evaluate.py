"""`tmnet eval`: the paper's evaluation of a trained run, and `tmnet eval representation | texture-vae`."""

from __future__ import annotations

import argparse
import sys

from tmnet_jax.cli.common import (
    COUNT,
    GUIDANCE,
    JSON_FILE,
    PAIRS,
    PATCH,
    QUIET,
    REGISTRATION,
    SEED,
    SIZE,
    SPLIT,
    TEMPERATURES,
    VGG16,
    VIEWS,
    bounded,
    registration_config,
    run_folder,
    sampling_options,
    split_config,
    weights_file,
)
from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.config import EvalConfig

D = EvalConfig()  # the evaluation's defaults


def _eval_run(args: argparse.Namespace) -> int:
    if not (args.workdir and args.data):
        raise TmnetError("tmnet eval needs --workdir RUN and --data DATASET (or a WHAT: representation, texture-vae)")
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.eval.run import evaluate_run, report_line

    config = EvalConfig(
        views=args.views,
        size=args.size,
        max_shapes=args.max_shapes,
        generated=args.generated,
        diversity_shapes=args.diversity_shapes,
        diversity_k=args.diversity_k,
        guided_shapes=args.guided_shapes,
        guided_k=args.guided_k,
        holes_k=args.holes_k,
        fid_reference=args.fid_reference,
        seed=args.seed,
        sampling=sampling_options(args),
    )
    r = evaluate_run(
        args.workdir,
        Dataset.open(args.data),
        config,
        args.json,
        vgg16=args.vgg16,
        lpips=weights_file(args.lpips, "--lpips", "LPIPS v0.1 (VGG16 trunk + linear heads)"),
        fid_weights=weights_file(args.fid_weights, "--fid-weights", "pytorch-fid's pt_inception-2015-12-05"),
        reference=args.reference,
        progress=not args.quiet,
    )
    print(report_line(r) + (f"; report {args.json}" if args.json else ""))
    return 0


def _eval_representation(args: argparse.Namespace) -> int:
    from tmnet_jax.eval.fidelity import RepresentationConfig, evaluate_representation
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.categories import get_category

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
            f"{shape['name']}: SSIM {shape['ssim']:.4f} (foreground {shape['foreground_ssim']:.4f}), "
            f"seam {shape['seam']:.4f}, Chamfer {shape['chamfer']:.4%}, "
            f"{shape['num_parts']} parts"
        )
    for item in report["failed"]:
        print(f"tmnet: skipped {item['path']}: {item['reason']}", file=sys.stderr)
    print(
        f"mean SSIM {report['mean_ssim']:.4f} (foreground {report['mean_foreground_ssim']:.4f}) over "
        f"{report['num_shapes']} shapes; {len(report['failed'])} skipped; "
        f"JSON in {args.json}"
    )
    return 0 if report["shapes"] or not report["failed"] else 1


def _eval_meshes(args: argparse.Namespace) -> int:
    from tmnet_jax.eval.meshes import evaluate_meshes
    from tmnet_jax.eval.render_compare import RenderProtocol

    lpips = weights_file(args.lpips, "--lpips", "LPIPS v0.1 (VGG16 trunk + linear heads)")
    if lpips is not None:
        from tmnet_jax.models.lpips import load_lpips

        lpips = load_lpips(lpips)
    report = evaluate_meshes(
        args.reference, args.predicted, RenderProtocol(args.views, args.size), lpips, args.json, not args.quiet
    )
    for row in report["per_shape"]:
        lp = "" if row["lpips"] is None else f", LPIPS {row['lpips']:.4f}"
        print(f"{row['shape']}: SSIM alpha {row['ssim_alpha']:.4f}, colour {row['ssim_color']:.4f}{lp}")
    for item in report["skipped"]:
        print(f"tmnet: skipped {item['shape']}: {item['reason']}", file=sys.stderr)
    if not report["shapes"]:
        print(f"tmnet: no predicted shape could be scored against {args.reference}", file=sys.stderr)
        return 2
    lp = "" if report["lpips"] is None else f", LPIPS {report['lpips']:.4f}"
    print(
        f"mean SSIM alpha {report['ssim_alpha']:.4f}, colour {report['ssim_color']:.4f}{lp} over {report['shapes']} "
        f"shapes ({args.views} views, {args.size} px); {len(report['skipped'])} skipped; JSON in {args.json}"
    )
    return 0


def _eval_texture_vae(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.eval.stages import evaluate_texture_vae
    from tmnet_jax.fileio import atomic_write_json
    from tmnet_jax.pipeline.stages import texture_vae_line
    from tmnet_jax.runs.config import check_dataset
    from tmnet_jax.runs.restore import load_texture_vaes

    dataset = Dataset.open(args.data)
    vaes, config = load_texture_vaes(args.workdir)
    check_dataset(config, dataset)
    result = evaluate_texture_vae(vaes, dataset, args.split) | {"checkpoint_step": vaes.checkpoint_step}
    if args.json:
        atomic_write_json(args.json, result)
    print(texture_vae_line(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "eval",
        parents=[QUIET, VGG16, TEMPERATURES, PAIRS],
        help="evaluate a trained run (or, with WHAT, one part of the system)",
        description=(
            "`tmnet eval --workdir RUN --data DATASET --json OUT`: the paper's evaluation of a trained run on the data "
            "set's test split, each metric with its protocol: autoencoding against the ground-truth meshes (Table 2: "
            "SSIM without colour and in colour, LPIPS with --lpips), texture PSNR, prior NLL, FID / KID of renders of "
            "generated shapes against the training shapes (Table 3, with --fid-weights; always FD / KID on the run's "
            "TextureVAE features), texturing diversity (Table 4: mean pairwise LPIPS and 1 - SSIM), novelty of "
            "generated shapes (nearest training shape by Chamfer on 1,024 points and by 6-view SSIM). "
            "`tmnet eval WHAT ...` evaluates one part, or other methods' meshes."
        ),
    )
    p.add_argument("--workdir", type=run_folder, help="run folder with every stage trained")
    p.add_argument("--data", help="prepared data set folder")
    p.add_argument("--json", type=JSON_FILE, help="write the report here")
    p.add_argument("--views", type=VIEWS, default=D.views, help=f"rendered views (default {D.views})")
    p.add_argument("--size", type=SIZE, default=D.size, help=f"render size in pixels (default {D.size})")
    p.add_argument("--max-shapes", type=COUNT, help="evaluate at most this many test shapes (default all)")
    p.add_argument(
        "--generated",
        type=COUNT,
        default=D.generated,
        help=f"generated shapes for FID / KID, novelty, part consistency and holes (default {D.generated})",
    )
    p.add_argument(
        "--diversity-shapes",
        type=COUNT,
        default=D.diversity_shapes,
        help=f"test shapes textured for diversity (default {D.diversity_shapes})",
    )
    p.add_argument(
        "--lpips",
        metavar="WEIGHTS.npz",
        help="LPIPS weights (VGG16 + v0.1 heads, docs/evaluation.md): diversity then reports LPIPS too",
    )
    p.add_argument(
        "--diversity-k",
        type=bounded(int, 2, 1000),
        default=D.diversity_k,
        help=f"textures per shape for diversity (default {D.diversity_k})",
    )
    p.add_argument(
        "--guided-shapes",
        type=COUNT,
        default=D.guided_shapes,
        help=f"image-guided runs: held-out shapes textured from a render of their ground truth (default "
        f"{D.guided_shapes})",
    )
    p.add_argument(
        "--guided-k",
        type=COUNT,
        default=D.guided_k,
        help=f"image-guided runs: guided and unguided samples per shape (default {D.guided_k})",
    )
    p.add_argument(
        "--holes-k",
        type=COUNT,
        default=D.holes_k,
        help=f"textures per held-out shape with holes in its seed part, for the holes report (default {D.holes_k})",
    )
    p.add_argument(
        "--guidance",
        type=GUIDANCE,
        default=D.sampling.guidance,
        help=f"image-guided runs: the guided samples' classifier-free guidance (default {D.sampling.guidance}; 0: "
        "plain)",
    )
    p.add_argument(
        "--fid-weights",
        metavar="WEIGHTS.npz",
        help="FID Inception weights (pytorch-fid's pt_inception-2015-12-05 as .npz, docs/evaluation.md): FID and KID "
        "of renders; without them FD / KID on the run's TextureVAE features only (not comparable with the paper)",
    )
    p.add_argument(
        "--fid-reference",
        type=COUNT,
        help="training shapes rendered for FID / KID (default all; a seeded random subset when fewer)",
    )
    p.add_argument(
        "--reference",
        metavar="RAW",
        help="raw folder of the ground-truth shapes for autoencoding and FID (default: the one `data prepare` "
        "recorded in the manifest; without one, the data set's textured boxes, as the report says)",
    )
    p.add_argument(
        "--seed", type=SEED, default=D.seed, help=f"seed of generated shapes and sampled textures (default {D.seed})"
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
        "meshes",
        parents=[QUIET],
        help="Table 2's protocol on any method's output meshes against ground-truth meshes",
        description=(
            "Render every shape of --reference (mesh files or folders of mesh files) and the shape of the same name "
            "in PRED from the same views under the same lighting and the reference's normalisation, and report SSIM "
            "without colour (grey, alpha kept: the paper's Table 2), SSIM in colour and, with --lpips, LPIPS. Shapes "
            "missing from PRED or failing to load are skipped and listed; a second run resumes from --json."
        ),
    )
    p.add_argument("predicted", metavar="PRED", help="folder of the shapes to score, named as in --reference")
    p.add_argument("--reference", required=True, metavar="GT", help="ground-truth shape, or folder of shapes")
    p.add_argument("--json", required=True, type=JSON_FILE, help="write the report here (and resume from it)")
    p.add_argument("--views", type=VIEWS, default=12, help="viewpoints (default 12)")
    p.add_argument("--size", type=SIZE, default=256, help="render size (default 256)")
    p.add_argument("--lpips", metavar="WEIGHTS.npz", help="LPIPS weights (docs/evaluation.md): report LPIPS too")
    p.set_defaults(func=_eval_meshes)

    p = eval_sub.add_parser(
        "texture-vae",
        help="held-out reconstruction quality of a trained TextureVAE",
        description=(
            "PSNR (RGB where alpha = 1), alpha accuracy, codebook perplexity per level and seam consistency of "
            "the decoded atlases of a data set split."
        ),
    )
    p.add_argument("--workdir", type=run_folder, required=True, help="run folder with a trained texture_vae stage")
    p.add_argument("--data", required=True, help="prepared data set folder")
    p.add_argument("--split", default="test", help="train or test (default test)")
    p.add_argument("--json", type=JSON_FILE, help="write the numbers to this JSON file")
    p.set_defaults(func=_eval_texture_vae)
