"""`tmnet generate`, `texture`, `interpolate`: results from a trained run."""

from __future__ import annotations

import argparse
from pathlib import Path

from tmnet_jax.cli.common import (
    BATCH_SHAPES,
    COUNT,
    GUIDANCE,
    GUIDANCE_DEFAULT,
    PAIRS,
    QUIET,
    RENDER,
    SAMPLING,
    TEMPERATURE,
    TEMPERATURES,
    VGG16,
    bounded,
    render_options,
    run_folder,
    sampling_options,
    weights_file,
)


def _generate(args: argparse.Namespace) -> int:
    if not args.geometry_only:
        from tmnet_jax.pipeline.generate import generate

        summary = generate(
            args.workdir,
            args.num,
            args.out,
            seed=args.seed,
            options=sampling_options(args),
            vgg16=args.vgg16,
            render=render_options(args),
            batch=args.batch_shapes,
            progress=not args.quiet,
        )
        per_shape = sum(summary["seconds_per_shape"]) / max(len(summary["seconds_per_shape"]), 1)
        print(
            f"{args.num} textured shapes in {args.out}/ ({per_shape:.1f} s per shape); gallery "
            f"{Path(args.out) / 'index.html'}"
        )
        return 0
    from tmnet_jax.pipeline.generate import generate_geometry

    dataset = None
    if args.data:
        from tmnet_jax.data.dataset import Dataset

        dataset = Dataset.open(args.data)
    summary = generate_geometry(
        args.workdir,
        args.num,
        args.out,
        seed=args.seed,
        temperature=args.geometry_temperature,
        mirror=args.mirror,
        floor=args.floor,
        dataset=dataset,
        progress=not args.quiet,
    )
    checks = summary["checks"]
    print(
        f"{args.num} shapes in {args.out}/ (contact_sheet.png, summary.json): {checks['finite']} finite, "
        f"{checks['in_unit_cube']} inside the unit cube, legs on the floor in {checks['legs_on_floor']}"
    )
    if "novelty" in summary:
        nov = summary["novelty"]
        print(
            f"nearest training shape (Chamfer, unit cube, {nov['points']} points): median "
            f"{nov['nearest_training']['median']:.4f}, min {nov['nearest_training']['min']:.4f}; an exact copy would "
            f"give about {nov['copy_floor']['median']:.4f}"
        )
    return 0


def _texture(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.guided import GuideOptions
    from tmnet_jax.pipeline.texture import texture_shape

    lpips = weights_file(args.lpips, "--lpips", "LPIPS v0.1 (VGG16 trunk + linear heads)")
    if lpips is not None:
        from tmnet_jax.models.lpips import load_lpips

        lpips = load_lpips(lpips)
    summary = texture_shape(
        args.workdir,
        args.shape,
        args.num,
        args.out,
        seed=args.seed,
        options=sampling_options(args),
        vgg16=args.vgg16,
        render=render_options(args),
        guide_options=GuideOptions(args.image, args.camera, args.best, lpips),
        progress=not args.quiet,
    )
    if "guide" in summary:
        g = summary["guide"]
        best = summary["ranked"][0] if summary["ranked"] else None
        print(
            f"guide {Path(args.image).name}: {g['camera']}, silhouette IoU {g['silhouette_iou']:.3f}, "
            f"{g['parts_seen']} parts seen" + (f"; most similar result {best}" if best else "")
        )
    print(
        f"{args.num} textures of {Path(args.shape).name} in {args.out}/ (registration "
        f"{summary['registration_seconds']:.1f} s, "
        f"{sum(summary['seconds_per_texture']) / args.num:.1f} s per texture); diversity (mean pairwise 1 - SSIM) "
        f"{summary['diversity_1_minus_ssim']:.3f}; gallery {Path(args.out) / 'index.html'}"
    )
    return 0


def _interpolate(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.interpolate import interpolate_shapes

    summary = interpolate_shapes(
        args.workdir, args.a, args.b, args.steps, args.out, render=render_options(args), progress=not args.quiet
    )
    print(
        f"{args.steps} steps from {Path(args.a).name} to {Path(args.b).name} in {args.out}/ (strip.png, index.html); "
        f"SP-VAE latent distance {summary['latent_distance']:.2f}"
    )
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "generate",
        parents=[SAMPLING, VGG16, RENDER, PAIRS, QUIET, TEMPERATURES],
        help="sample new shapes from a trained run",
        description=(
            "Sample shapes from the SP-VAE prior and decode them with the PartVAEs: structure, parts, features -> "
            "vertices, symmetric pairs mirrored, floor parts on one floor; then the seed part's texture from its "
            "top and "
            "bottom priors, and the other parts' textures conditioned on it. Writes per shape OUT/shape_<seed>_<k>/"
            "{shape.glb, shape.obj + .mtl + RGBA PNGs, structure.json, renders/view_NN.png, views.png, preview.png}, "
            "OUT/index.html (a gallery of every result) and OUT/summary.json. With --geometry-only writes per shape "
            "OUT/shape_<seed>_<k>/{shape.obj, parts/<part>.obj, structure.json, preview.png}, OUT/contact_sheet.png "
            "and "
            "OUT/summary.json (checks; with --data also novelty against the training shapes). Sample k depends only on "
            "(seed, k)."
        ),
    )
    p.add_argument(
        "--workdir", type=run_folder, required=True, help="run folder with trained part_vae and sp_vae stages"
    )
    p.add_argument("--num", type=COUNT, default=16, help="number of shapes (default 16)")
    p.add_argument("--geometry-only", action="store_true", help="untextured shapes (the boxes) only")
    p.add_argument(
        "--batch-shapes",
        type=COUNT,
        default=BATCH_SHAPES,
        help=f"textured shapes drawn together, their parts in one batch per prior (default {BATCH_SHAPES}; the "
        "results do not depend on it, the speed and the memory do)",
    )
    p.add_argument(
        "--data", help="geometry only: training data set, to also report novelty (nearest training shape by Chamfer)"
    )
    p.add_argument(
        "--no-mirror",
        dest="mirror",
        action="store_false",
        help="geometry only: do not make symmetric pairs exact mirrors",
    )
    p.add_argument(
        "--no-floor",
        dest="floor",
        action="store_false",
        help="geometry only: do not move floor parts to one floor level",
    )
    p.set_defaults(func=_generate)

    p = sub.add_parser(
        "texture",
        parents=[SAMPLING, VGG16, RENDER, PAIRS, QUIET],
        help="sample textures for a given untextured shape",
        description=(
            "Shape-conditioned texturing: convert a raw shape folder (one mesh per part, named after the category's "
            "part "
            "list) to the box representation, encode each part's geometry with its PartVAE and sample --num textures "
            "(the seed part first, the others conditioned on it). Writes OUT/<shape>_<k>/ (GLB, OBJ + MTL + RGBA PNGs, "
            "12 views), OUT/index.html and OUT/summary.json (timings, diversity as mean pairwise 1 - SSIM). With "
            "--image (a run with image-guided priors): the textures follow the image, seen from --camera or from a "
            "camera estimated by fitting the shape's silhouette; OUT/guide/ holds the image, the camera and the part "
            "masks, each result a render from that camera beside the image (docs/image-guided.md)."
        ),
    )
    p.add_argument(
        "--workdir", type=run_folder, required=True, help="run folder with every stage trained (tmnet train all)"
    )
    p.add_argument("--shape", required=True, help="raw shape folder of the run's category")
    p.add_argument("--num", type=COUNT, default=4, help="number of textures (default 4)")
    p.add_argument(
        "--temperature", type=TEMPERATURE, default=1.0, help="sampling temperature of the priors (default 1.0)"
    )
    p.add_argument("--image", metavar="PHOTO", help="guide image (PNG, JPEG, ...; alpha or a plain background)")
    p.add_argument("--camera", metavar="CAM.json", help="the guide image's camera (default: estimated)")
    p.add_argument("--best", action="store_true", help="list the results most similar to the image first")
    p.add_argument("--lpips", metavar="WEIGHTS.npz", help="rank by LPIPS with these weights (default: SSIM)")
    p.add_argument(
        "--guidance",
        type=GUIDANCE,
        default=GUIDANCE_DEFAULT,
        help=f"how strongly the textures follow --image: classifier-free guidance, 0 = the paper's plain "
        f"conditional sampling (default {GUIDANCE_DEFAULT})",
    )
    p.set_defaults(func=_texture)

    p = sub.add_parser(
        "interpolate",
        parents=[RENDER, QUIET],
        help="textured shapes between two prepared shapes",
        description=(
            "Interpolate two prepared shapes (DATASET/shapes/<name> folders): geometry in the SP-VAE latent space, "
            "textures in the TextureVAE's continuous z_e maps (quantised, then decoded). Writes OUT/step_<k>/ (GLB, "
            "OBJ, "
            "views), OUT/strip.png, OUT/index.html and OUT/summary.json."
        ),
    )
    p.add_argument(
        "--workdir",
        type=run_folder,
        required=True,
        help="run folder with the PartVAE, SP-VAE and TextureVAE stages trained",
    )
    p.add_argument("--a", required=True, help="first prepared shape folder (t = 0)")
    p.add_argument("--b", required=True, help="second prepared shape folder (t = 1)")
    p.add_argument(
        "--steps", type=bounded(int, 2, 10_000), default=5, help="number of shapes including both ends (default 5)"
    )
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=_interpolate)
