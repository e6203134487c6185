"""Pieces every `tmnet` command group shares: parent parsers for the common flags and small helpers."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tmnet_jax.errors import TmnetError
from tmnet_jax.sampling.options import SamplingOptions

# the largest seed NumPy and JAX accept
MAX_SEED = 2**32 - 1


def bounded(kind: type, low: float | None = None, high: float | None = None):
    """An argparse `type`: a finite number of `kind` (int or float) within [low, high]; anything else is
    argparse's one-line usage error (exit status 2) instead of a traceback or an absurd allocation later."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if kind is int else 'a number'}, got {text!r}"
            ) from None
        if not math.isfinite(value) or (low is not None and value < low) or (high is not None and value > high):
            span = f"at least {low}" if high is None else f"from {low} to {high}"
            raise argparse.ArgumentTypeError(f"must be {span}, got {text}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in some messages
    return parse


def output_file(*suffixes: str):
    """An argparse `type`: the path of a file to write, ending in one of `suffixes`, that is not a folder and
    whose parent is not a file; checked before any work starts."""
    from pathlib import Path

    def parse(text: str) -> Path:
        path = Path(text)
        if path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(f"{text}: the file name must end in {' or '.join(suffixes)}")
        if path.is_dir():
            raise argparse.ArgumentTypeError(f"{text} is a folder, not a file name")
        above = next((p for p in path.parents if p.exists()), None)
        if above is not None and not above.is_dir():
            raise argparse.ArgumentTypeError(f"{text}: {above} is a file, not a folder")
        return path

    parse.__name__ = "path"
    return parse


JSON_FILE = output_file(".json")
MESH_FILE = output_file(".obj", ".ply", ".glb", ".stl", ".off")
SEED = bounded(int, 0, MAX_SEED)
COUNT = bounded(int, 1, 1_000_000)
VIEWS = bounded(int, 1, 360)
# 4096 px renders already take ~1 GB of buffers
SIZE = bounded(int, 16, 4096)
# patch size: 8 texels is the smallest the TextureVAE's two downsamplings leave a grid for; 2048 makes
# 8192 x 6144 atlases (200 MB each)
PATCH = bounded(int, 8, 2048)
TEMPERATURE = bounded(float, 1e-3, 100.0)
FRACTION = bounded(float, 0.0, 0.99)
# classifier-free guidance strength of a guide image; far above ~10 the logits are all guide
GUIDANCE = bounded(float, 0.0, 50.0)
SAMPLING_DEFAULTS = SamplingOptions()
GUIDANCE_DEFAULT = SAMPLING_DEFAULTS.guidance


def sampling_options(args: argparse.Namespace):
    """The `tmnet_jax.sampling.options.SamplingOptions` of a command's flags (those it does not have keep their
    defaults)."""
    names = ("temperature", "geometry_temperature", "guidance", "share_mirrored")
    return SamplingOptions(**{n: getattr(args, n) for n in names if hasattr(args, n)})


def render_options(args: argparse.Namespace):
    """The `tmnet_jax.geometry.render.RenderOptions` of --views and --size."""
    from tmnet_jax.geometry.render import RenderOptions

    return RenderOptions(args.views, args.size)


def run_folder(value: str) -> str:
    """argparse type of --workdir for commands that read a run: the path, or the packaged folder of a shipped
    run's name (demo-chair) when no such path exists."""
    from tmnet_jax.runs.shipped import resolve_run

    return str(resolve_run(value))


BATCH_SHAPES = 8  # the library's (tmnet_jax.pipeline.generate.DEFAULT_BATCH_SHAPES), kept off jax's import


def parent(build) -> argparse.ArgumentParser:
    """A parent parser (no help of its own) whose flags `build(parser)` adds."""
    p = argparse.ArgumentParser(add_help=False)
    build(p)
    return p


def _quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _registration(p: argparse.ArgumentParser) -> None:
    p.add_argument("--oriented", action="store_true", help="start from an oriented instead of an axis-aligned box")
    p.add_argument(
        "--iterations", type=bounded(int, 1, 100_000), default=40, help="registration iterations (default 40)"
    )
    p.add_argument(
        "--authors-energy", action="store_true", help="use exactly the authors' energy (no target-to-box coverage term)"
    )


def _split(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--parts",
        choices=["components", "groups"],
        default="components",
        help="how a single mesh file becomes parts (default: connected components)",
    )
    p.add_argument(
        "--max-parts",
        type=bounded(int, 1, 10_000),
        default=16,
        help="merge the smallest pieces beyond this many parts (default 16)",
    )


def _render(p: argparse.ArgumentParser) -> None:
    p.add_argument("--views", type=VIEWS, default=12, help="rendered views per result (default 12)")
    p.add_argument("--size", type=SIZE, default=256, help="render size in pixels (default 256)")


def _vgg16(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vgg16", metavar="WEIGHTS.npz", help="the VGG16 weights the run was encoded with (if it was)")


def _pairs(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--independent-pairs",
        dest="share_mirrored",
        action="store_false",
        help="sample both parts of a mirror pair (left / right legs, arms) on their own, as the paper "
        "does, instead of giving the second the first one's texture",
    )


def _sampling(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=SEED, default=0, help="sampling seed (default 0)")


def _temperatures(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--temperature",
        type=TEMPERATURE,
        default=SAMPLING_DEFAULTS.temperature,
        help=f"sampling temperature of the texture priors (default {SAMPLING_DEFAULTS.temperature})",
    )
    p.add_argument(
        "--geometry-temperature",
        type=TEMPERATURE,
        default=SAMPLING_DEFAULTS.geometry_temperature,
        help="scale of the SP-VAE prior draws, the generated shapes' geometry (default "
        f"{SAMPLING_DEFAULTS.geometry_temperature})",
    )


QUIET = parent(_quiet)
REGISTRATION = parent(_registration)
SPLIT = parent(_split)
RENDER = parent(_render)
VGG16 = parent(_vgg16)
PAIRS = parent(_pairs)
SAMPLING = parent(_sampling)
TEMPERATURES = parent(_temperatures)  # of generated shapes


def registration_config(args: argparse.Namespace):
    """The RegistrationConfig of the registration flags."""
    from tmnet_jax.geometry.registration import RegistrationConfig

    return RegistrationConfig(
        iterations=args.iterations,
        oriented=args.oriented,
        w_coverage=0.0 if args.authors_energy else RegistrationConfig.w_coverage,
    )


def split_config(args: argparse.Namespace):
    """The SplitConfig of the split flags."""
    from tmnet_jax.geometry.parts import SplitConfig

    return SplitConfig(mode=args.parts, max_parts=args.max_parts)


def weights_file(path: str | None, flag: str, network: str) -> str | None:
    """`path` when it names a file; TmnetError naming the flag and the expected weights otherwise."""
    if path is not None and not Path(path).is_file():
        raise TmnetError(
            f"{path}: no such file ({flag} expects {network} weights converted to .npz; see docs/evaluation.md)"
        )
    return path
