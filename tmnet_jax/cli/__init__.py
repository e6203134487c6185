"""The `tmnet` command: a thin layer over the pipeline functions, one module per command group.

Errors on bad input (tmnet_jax.errors.TmnetError) are printed as one line,
without a traceback, and exit with status 2. docs/cli.md lists every command.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from tmnet_jax import __version__
from tmnet_jax.cli import data, demo, evaluate, geometry, imports, info, reproduce, results, study, train, view
from tmnet_jax.compile_cache import configure_compile_cache
from tmnet_jax.errors import TmnetError

# The command groups in the order `tmnet --help` lists them; each registers its commands.
GROUPS = (demo, geometry, evaluate, study, reproduce, data, train, results, view, info, imports)


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (and exit status 2), like every other tmnet error.
    Sub-command parsers inherit the class."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="tmnet", description="TM-NET textured mesh generation in JAX.")
    parser.add_argument("--version", action="version", version=f"tmnet-jax {__version__}")
    parser.add_argument(
        "--compile-cache",
        metavar="DIR",
        help="keep compiled programs in DIR, so that the next process need not compile them again; off: none "
        "(default: $TMNET_COMPILE_CACHE, else ~/.cache/tmnet-jax/xla; docs/cli.md#compilation-cache)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for group in GROUPS:
        group.register(sub)
    return parser


def _one_line_warning(message, category, filename, lineno, line=None) -> str:
    return f"tmnet: warning: {message}\n"


def main(argv: list[str] | None = None) -> int:
    warnings.formatwarning = _one_line_warning
    args = build_parser().parse_args(argv)
    configure_compile_cache(args.compile_cache)
    try:
        code = _run(args)
    except Exception:
        if _one_of_several_processes():
            sys.excepthook(*sys.exc_info())  # a bug, not bad input: reported as Python reports any uncaught one
            _leave_now(1)
        raise
    if code and _one_of_several_processes():
        _leave_now(code)
    return code


def _one_of_several_processes() -> bool:
    """Whether this process is one of a multi-process JAX run (`jax.distributed` started)."""
    return "jax" in sys.modules and sys.modules["jax"].distributed.is_initialized()


def _leave_now(code: int) -> None:
    """Exit at once with `code`, skipping JAX's exit handler: it waits up to 5 min for the other processes at
    a shutdown barrier, while they wait for this one at their next barrier or collective. launch/local.py
    (or srun) then stops the others; failing that, the coordination service does when this one is gone."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _run(args: argparse.Namespace) -> int:
    """args.func(args), with bad input turned into one error line and exit status 2."""
    try:
        return args.func(args)
    except TmnetError as exc:
        print(f"tmnet: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # the reader of our output left (`tmnet info RUN | head`): not an error of ours
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at the exit's flush
        return 0
    except OSError as exc:  # a path the user named that cannot be read or written (missing, a file, full disk)
        where = f"{exc.filename}: " if exc.filename else ""
        hint = " (a folder was expected there)" if isinstance(exc, (FileExistsError, NotADirectoryError)) else ""
        print(f"tmnet: error: {where}{exc.strerror or exc}{hint}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tmnet: interrupted", file=sys.stderr)
        return 130
