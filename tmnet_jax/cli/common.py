"""Pieces every `tmnet` command group shares: parent parsers for the common flags and small helpers."""

from __future__ import annotations

import argparse


def parent(build) -> argparse.ArgumentParser:
    """A parent parser (no help of its own) whose flags `build(parser)` adds."""
    p = argparse.ArgumentParser(add_help=False)
    build(p)
    return p


def _quiet(p: argparse.ArgumentParser) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress output")


def _registration(p: argparse.ArgumentParser) -> None:
    p.add_argument("--oriented", action="store_true", help="start from an oriented instead of an axis-aligned box")
    p.add_argument("--iterations", type=int, default=40, help="registration iterations (default 40)")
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
        "--max-parts", type=int, default=16, help="merge the smallest pieces beyond this many parts (default 16)"
    )


def _render(p: argparse.ArgumentParser) -> None:
    p.add_argument("--views", type=int, default=12, help="rendered views per result (default 12)")
    p.add_argument("--size", type=int, default=256, help="render size in pixels (default 256)")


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
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")


QUIET = parent(_quiet)
REGISTRATION = parent(_registration)
SPLIT = parent(_split)
RENDER = parent(_render)
VGG16 = parent(_vgg16)
PAIRS = parent(_pairs)
SAMPLING = parent(_sampling)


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
