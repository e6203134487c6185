"""`tmnet train <stage>`, `tmnet train all` and `tmnet encode`: every stage through `pipeline.stages.run_stages`."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from tmnet_jax.cli.common import QUIET, bounded, parent


def _train_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config", required=True, help="run config: a packaged name (tiny, real_chair, chair, ...) or a file"
    )
    p.add_argument("--data", required=True, help="prepared data set folder (tmnet data prepare)")
    p.add_argument("--workdir", required=True, help="run folder (RUN)")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a config field, e.g. texture_train.steps=50 (repeatable)",
    )
    p.add_argument("--devices", type=bounded(int, 1, 100_000), help="use only the first N devices (default: all)")
    p.add_argument("--no-eval", dest="eval", action="store_false", help="skip the held-out evaluation")
    p.add_argument(
        "--allow-other-data",
        action="store_true",
        help="go on training a run on another data set than the one it was started on (RUN/dataset.json)",
    )


TRAIN = parent(_train_flags)


def _stage_line(summary: dict, workdir: str, devices: int, unit: str = "") -> str:
    stage = summary["stage"]
    if "skipped" in summary:
        return f"{stage}: skipped ({summary['skipped']}); such parts take the seed part's texture"
    if summary["trained_steps"] == 0:
        return f"{stage}: already trained to step {summary['steps']} in {Path(workdir) / stage}/"
    end, best = summary["resumed_from"] + summary["trained_steps"], summary.get("best")
    stopped = f"; stopped early at step {end} of {summary['steps']}" if summary.get("stopped_early") else ""
    kept = f"{stopped}; kept step {best['step']} (held-out loss {best['held_out_loss']:.4f})" if best else ""
    return (
        f"{stage}: trained steps {summary['resumed_from']}..{end} on {devices} devices "
        f"in {summary['seconds']:.1f} s; loss {summary['final'].get('loss', float('nan')):.4f}{unit}{kept}; "
        f"checkpoints in {Path(workdir) / stage / 'checkpoints'}/"
    )


def _report(args: argparse.Namespace, dataset, devices: int):
    """The terminal lines after each stage of `run_stages`."""

    def report(spec, summary: dict) -> None:
        if spec.name == "part_vae":
            for group in summary["groups"].values():
                print(_stage_line(group, args.workdir, devices))
            for group in summary["skipped"]:
                print(f"part_vae/{group}: no training parts in {dataset.root}; never generated", file=sys.stderr)
            if summary["latents"]:
                print(f"part latents of {len(dataset.shapes)} shapes in {summary['latents']}")
        elif spec.name == "texture_vae" and "parts" in summary:  # one TextureVAE per part
            for part in summary["parts"].values():
                print(_stage_line(part, args.workdir, devices))
            for part, why in summary["skipped"].items():
                print(f"texture_vae/{part}: skipped ({why}); the seed part's model serves it", file=sys.stderr)
        elif spec.name == "image_condition":
            print(
                f"image-condition: guide renders of {summary['shapes']} shapes ({summary['rendered']} rendered, "
                f"{summary['kept']} already there, {len(summary['skipped'])} skipped; {summary['wall_seconds']:.1f} s) "
                f"in {Path(args.workdir) / spec.name}/"
            )
            for shape, why in summary["skipped"].items():
                print(f"tmnet: skipped {shape}: {why}", file=sys.stderr)
        elif spec.name == "encoded":
            print(
                f"encode: {summary['encoded']} shapes encoded, {summary['skipped']} already there, "
                f"{len(summary['failed'])} failed ({summary['wall_seconds']:.1f} s)"
            )
            for item in summary["failed"]:
                print(f"tmnet: skipped {item['shape']}: {item['reason']}", file=sys.stderr)
        else:
            print(
                _stage_line(summary, args.workdir, devices, " nats/token" if spec.name.startswith("pixelsnail") else "")
            )
        if "eval" in summary and spec.eval_line is not None:
            print(spec.eval_line(summary["eval"]))
        elif "eval_skipped" in summary:
            print(f"{spec.name}: {summary['eval_skipped']}; evaluate in one process with `tmnet eval`")

    return report


def _train(args: argparse.Namespace, choose) -> int:
    """Train the stages choose(config) returns, for the config of args."""
    from tmnet_jax.train.mesh import initialize_distributed

    initialize_distributed()  # before any other JAX use; a no-op unless launched multi-host
    import jax

    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.pipeline.stages import StageContext, run_stages
    from tmnet_jax.runs.config import load_config, override
    from tmnet_jax.train.mesh import data_mesh

    config = override(load_config(args.config), args.set or [])
    specs = choose(config)
    dataset = Dataset.open(args.data)
    mesh = data_mesh(args.devices)
    options = {
        "groups": getattr(args, "group", None),
        "encoded": getattr(args, "encoded", None),
        "vgg16": getattr(args, "vgg16", None),
        "allow_other_data": args.allow_other_data,
    }
    ctx = StageContext(config, dataset, Path(args.workdir), mesh, not args.quiet, options)
    lead = jax.process_index() == 0
    results = run_stages(
        specs, ctx, evaluate=args.eval, report=_report(args, dataset, mesh.devices.size) if lead else None
    )
    if lead and len(specs) > 1:
        from tmnet_jax.pipeline.plots import plot_run

        plots = plot_run(args.workdir)
        print(f"all stages done in {results['seconds'] / 60:.1f} min; run folder {args.workdir}/")
        print(f"training plots: {plots[0].parent / 'index.html'} ({len(plots)} stages; `tmnet plot` redraws them)")
    return 0


def _train_one(name: str):
    def run(args: argparse.Namespace) -> int:
        from tmnet_jax.pipeline import stages

        spec = {
            "part_vae": stages.PART_VAES,
            "sp_vae": stages.SP_VAES,
            "texture_vae": stages.TEXTURE_VAES,
            "image_condition": stages.IMAGE_CONDITION,
        }[name]
        return _train(args, lambda config: [spec])

    return run


def _train_prior(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.stages import prior_spec

    return _train(args, lambda config: [prior_spec(config, args.level, args.part)])


def _train_all(args: argparse.Namespace) -> int:
    from tmnet_jax.pipeline.stages import all_stages

    return _train(args, all_stages)


def _encode(args: argparse.Namespace) -> int:
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.runs.layout import RunLayout
    from tmnet_jax.train.encode import encode_dataset

    index = encode_dataset(args.workdir, Dataset.open(args.data), args.out, vgg16=args.vgg16, progress=not args.quiet)
    out = Path(args.out) if args.out else RunLayout(args.workdir).encoded_dir
    print(
        f"index maps of {index['encoded'] + index['skipped']} shapes in {out}/ ({index['encoded']} encoded, "
        f"{index['skipped']} already there; checkpoint step {index['checkpoint_step']}; "
        f"top {'x'.join(map(str, index['top_shape']))}, bottom {'x'.join(map(str, index['bottom_shape']))} per part)"
    )
    for item in index["failed"]:
        print(f"tmnet: skipped {item['shape']}: {item['reason']}", file=sys.stderr)
    return 0


VGG16_HELP = (
    "texture features from a local VGG16 weights file (torchvision's state_dict saved as .npz; see "
    "docs/models.md) instead of the pooled TextureVAE features"
)


def register(sub) -> None:
    p = sub.add_parser("train", help="train a stage of the model")
    train_sub = p.add_subparsers(dest="train_command", metavar="STAGE", required=True)
    p = train_sub.add_parser(
        "texture-vae",
        parents=[TRAIN, QUIET],
        help="train the TextureVAE (VQ-VAE-2) on the data set's atlases",
        description=(
            "Train the two-level TextureVAE on the training split's part atlases, data-parallel over all devices "
            "(or --devices N). Writes RUN/texture_vae/{config.json, metrics.jsonl, tensorboard/, checkpoints/}; "
            "running the same command again resumes from the newest checkpoint. Then evaluates the test split "
            "(RUN/texture_vae/eval.json). With --set texture_vaes=per_part (and others_priors=per_part): one "
            "TextureVAE per part, each on its part's patches, in RUN/texture_vae/<part>/. "
            "Multi-host: see launch/README.md."
        ),
    )
    p.set_defaults(func=_train_one("texture_vae"))

    p = train_sub.add_parser(
        "all",
        parents=[TRAIN, QUIET],
        help="train every stage in the paper's order",
        description=(
            "Train (or resume) every stage in the paper's order: the PartVAEs, the SP-VAE, the TextureVAE, "
            "encoding, the "
            "seed part's top and bottom priors, then the other parts' priors (conditioned on the seed texture's "
            "features). Each stage is resumable and skipped when finished, so running the command again continues a "
            "killed run; each is evaluated on the test split after training (RUN/<stage>/eval.json), as `tmnet train "
            "<stage>` does. Evaluate the whole run with `tmnet eval`."
        ),
    )
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help=VGG16_HELP)
    p.set_defaults(func=_train_all)

    p = train_sub.add_parser(
        "part-vae",
        parents=[TRAIN, QUIET],
        help="train the PartVAEs (one per part group) on the parts' ACAP features",
        description=(
            "Train one PartVAE per part group (with part_vae_share, left / right and numbered copies share one: chair "
            "back, seat, legs, arms) on the training split's normalised ACAP features. Writes RUN/part_vae/<group>/ "
            "like "
            "every stage (resumes), RUN/part_vae/{normalizer.json, groups.json} and the part latents of every shape "
            "(RUN/part_vae/latents.npz, the SP-VAE's input); then reports the held-out vertex error (eval.json)."
        ),
    )
    p.add_argument("--group", action="append", help="train only this part group (repeatable; default all)")
    p.set_defaults(func=_train_one("part_vae"))

    p = train_sub.add_parser(
        "sp-vae",
        parents=[TRAIN, QUIET],
        help="train the SP-VAE on structure codes and part latents",
        description=(
            "Train the SP-VAE on the training shapes' structure codes and PartVAE latents (RUN/part_vae/latents.npz: "
            "train the PartVAEs first). Writes RUN/sp_vae/ like every stage (resumes); then decodes the held-out "
            "shapes "
            "to meshes and reports Chamfer distance and part existence accuracy (eval.json)."
        ),
    )
    p.set_defaults(func=_train_one("sp_vae"))

    p = train_sub.add_parser(
        "image-condition",
        parents=[TRAIN, QUIET],
        help="render the guide images of an image-guided run (image_condition.enabled)",
        description=(
            "Render every shape's textured ground truth from image_condition.views random cameras near the "
            "evaluation views, with per-part masks from the same rays, into RUN/image_condition/<shape>.npz (with "
            "image_condition.features=vgg16, also the VGG16 logits of every part's crop: pass --vgg16). Resumes: "
            "files made with the same settings are kept; a shape whose ground truth cannot be read is skipped and "
            "reported. The image-guided top priors (tmnet train pixelsnail --level top) train on them. "
            "docs/image-guided.md."
        ),
    )
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help="VGG16 weights for image_condition.features=vgg16")
    p.set_defaults(func=_train_one("image_condition"))

    p = train_sub.add_parser(
        "pixelsnail",
        parents=[TRAIN, QUIET],
        help="train a PixelSNAIL prior on the encoded index maps",
        description=(
            "Train one conditional PixelSNAIL prior on RUN/encoded (tmnet encode): --level top (conditioned on the "
            "part's "
            "geometry, and for --part others also the seed part's texture features) or --level bottom (conditioned on "
            "the part's top map; with texture_vae.layout=atlas also --level middle, and the bottom is then conditioned "
            "on the middle map). Writes RUN/pixelsnail_<level>_<part>/ like every stage, resumes, then reports "
            "held-out "
            "negative log-likelihood in bits per token against a unigram baseline (eval.json)."
        ),
    )
    p.add_argument(
        "--level", required=True, choices=("top", "middle", "bottom"), help="which index map (middle: whole atlases)"
    )
    p.add_argument(
        "--part",
        required=True,
        help="seed (the seed part), others (the other parts' shared prior) or, with others_priors=per_part, a part "
        "name",
    )
    p.add_argument("--encoded", help="encoded maps folder (default RUN/encoded)")
    p.set_defaults(func=_train_prior)

    p = sub.add_parser(
        "encode",
        parents=[QUIET],
        help="index maps of every part with a trained TextureVAE",
        description=(
            "Encode every shape of the data set with RUN/texture_vae's newest checkpoint: writes RUN/encoded/<shape>"
            ".npz (top and bottom index maps of each part's six patches stacked vertically, pooled texture features) "
            "and RUN/encoded/index.json. A second run skips shapes encoded with the same checkpoint."
        ),
    )
    p.add_argument("--workdir", required=True, help="run folder with a trained texture_vae stage")
    p.add_argument("--data", required=True, help="prepared data set folder")
    p.add_argument("--out", help="output folder (default RUN/encoded)")
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help=VGG16_HELP)
    p.set_defaults(func=_encode)
