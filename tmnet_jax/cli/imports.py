"""`tmnet import-checkpoint`: a PyTorch checkpoint of the reference code as a stage of a run."""

from __future__ import annotations

import argparse

# The same names as tmnet_jax.runs.imports.SOURCES / KINDS (not imported here: building the parser loads no JAX).
SOURCES = ("tmnet-pytorch", "rosinality")
KINDS = ("vqvae", "pixelsnail-top", "pixelsnail-bottom", "geovae", "spvae")


def cmd_import(args: argparse.Namespace) -> int:
    from tmnet_jax.runs.config import load_config, override
    from tmnet_jax.runs.imports import import_checkpoint

    config = override(load_config(args.config), args.set or [])
    order = None
    if args.template:
        from tmnet_jax.data.importers.tmnet_layout import read_template_vertices, vertex_map
        from tmnet_jax.geometry.box import template_box

        order = vertex_map(read_template_vertices(args.template), template_box(config.category))
    normalizer = None
    if args.authors_ranges:
        from tmnet_jax.geometry.acap import FeatureNormalizer

        normalizer = FeatureNormalizer.authors_chair()
    elif args.data:
        from tmnet_jax.data.dataset import Dataset

        normalizer = Dataset.open(args.data).normalizer
    done = import_checkpoint(
        args.source,
        args.kind,
        args.weights,
        config,
        args.out,
        part=args.part,
        group=args.group,
        vertex_order=order,
        normalizer=normalizer,
    )
    print(f"{done.stage}: {done.values:,} values from {args.weights} ({args.source} {args.kind}) -> {done.folder}")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "import-checkpoint",
        help="a checkpoint of the authors' or rosinality's PyTorch code as a stage of a run",
        description=(
            "Convert a reference state dict (an .npz of it, or the .pt / .pth itself when torch is installed, read "
            "with weights_only=True) onto the networks that --config describes and write it as a stage of --out, "
            "where training would have put it: RUN/<stage>/config.json, an orbax checkpoint at step 0 and "
            "RUN/<stage>/import.json (source file and its sha256). Stages: vqvae -> texture_vae, pixelsnail-top / "
            "pixelsnail-bottom -> pixelsnail_<level>_<--part>, geovae -> part_vae/<--group>, spvae -> sp_vae. "
            "The packaged configs tmnet_pytorch and rosinality describe the references exactly. A file that does not "
            "fit the config is refused with every offending key and both shapes, and nothing is written."
        ),
    )
    p.add_argument("weights", help="the state dict: .npz (docs/reference.md#exporting-a-state-dict), .pt or .pth")
    p.add_argument("--from", dest="source", required=True, choices=SOURCES, help="the code that wrote it")
    p.add_argument("--kind", required=True, choices=KINDS, help="which network it is")
    p.add_argument(
        "--config", required=True, help="run config describing the network: tmnet_pytorch, rosinality, or a file"
    )
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a config field (repeatable)")
    p.add_argument("--out", required=True, help="run folder (RUN) to write the stage into")
    p.add_argument("--part", default="seed", help="priors: the prior key, seed (default), others or a part name")
    p.add_argument("--group", help="geovae: the PartVAE group it becomes (e.g. back, seat, leg)")
    p.add_argument(
        "--data",
        help="geovae: the prepared data set of its training shapes, whose ACAP feature ranges its inputs were "
        "normalised with (written to RUN/part_vae/normalizer.json)",
    )
    p.add_argument(
        "--authors-ranges",
        action="store_true",
        help="geovae: the authors' chair feature ranges (log R in [-3.14214, 3.14224], S in [-6.70715, 14.3377])",
    )
    p.add_argument(
        "--template",
        help="geovae: the authors' template mesh in their vertex order (e.g. cube_std.obj) when it differs from ours",
    )
    p.set_defaults(func=cmd_import)
