"""JAX's persistent compilation cache for the `tmnet` command: a second process that compiles the same
programs (the same run, sizes and batch) loads them from disk instead of compiling them again.

Where the cache lives, first match wins:
1. `tmnet --compile-cache DIR` (`off` turns the cache off);
2. the environment variable TMNET_COMPILE_CACHE (a folder, or `off`);
3. JAX's own JAX_COMPILATION_CACHE_DIR, left as it is;
4. `$XDG_CACHE_HOME/tmnet-jax/xla`, else `~/.cache/tmnet-jax/xla`.

The cache holds compiled XLA programs keyed by the program, the compiler options, the device and the
JAX version, so a stale entry is never used for a changed program; the folder can be deleted at any time.
Its size is capped (COMPILE_CACHE_BYTES, least recently used entries go first), which also makes JAX
lock the folder while it reads or writes, so that processes sharing it never read a half-written entry.
Its subfolder `programs/` holds the traced programs of `program_cache.py`, so that a second process does not
trace the samplers again either.
"""

from __future__ import annotations

import importlib.util
import os
import sys
import warnings
from pathlib import Path

OFF = "off"
COMPILE_CACHE_BYTES = 4 << 30
PROGRAMS = "programs"  # the traced programs (program_cache.py), a subfolder that JAX's cache does not look in
# a compilation faster than this is not stored: a small one costs about as much to look up as to compile, and
# every stored entry makes JAX's size cap scan the folder once more on each write
MIN_COMPILE_SECONDS = 0.2


def default_cache_dir() -> Path:
    """$XDG_CACHE_HOME/tmnet-jax/xla, else ~/.cache/tmnet-jax/xla."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "tmnet-jax" / "xla"


def _off(choice: str | None) -> bool:
    return choice is not None and choice.strip().lower() in (OFF, "")


def resolve_cache_dir(flag: str | None) -> Path | None:
    """The cache folder the module docstring's order picks for the --compile-cache value `flag` (None: not
    given); None when the cache is off or JAX_COMPILATION_CACHE_DIR already names one (JAX uses that)."""
    choice = flag if flag is not None else os.environ.get("TMNET_COMPILE_CACHE")
    if _off(choice) or (choice is None and os.environ.get("JAX_COMPILATION_CACHE_DIR")):
        return None
    return Path(choice).expanduser() if choice is not None else default_cache_dir()


def _apply(settings: dict[str, object]) -> None:
    """Set JAX config options as the environment variables JAX reads on import (the commands import it lazily,
    so `tmnet --help` stays fast; processes started from here inherit them), and directly as well when JAX is
    imported already (tmnet called from Python)."""
    for name, value in settings.items():
        if value is None:
            os.environ.pop(name.upper(), None)
        else:
            os.environ[name.upper()] = str(value)
    if "jax" in sys.modules:
        import jax

        for name, value in settings.items():
            jax.config.update(name, value)


def configure_compile_cache(flag: str | None = None) -> Path | None:
    """Turn JAX's persistent compilation cache on in the folder `resolve_cache_dir(flag)` picks (or off), before
    the first compilation; returns the folder (None: off, or JAX's own setting kept). A folder that cannot be
    created is one warning, and the command goes on without the cache."""
    from tmnet_jax import program_cache

    program_cache.configure(None)
    if _off(flag if flag is not None else os.environ.get("TMNET_COMPILE_CACHE")):
        _apply({"jax_compilation_cache_dir": None})
        return None
    folder = resolve_cache_dir(flag)
    if folder is None:
        return None
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        warnings.warn(
            f"{folder}: cannot hold the compilation cache ({exc.strerror or exc}); compiling without it", stacklevel=2
        )
        return None
    settings: dict[str, object] = {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_SECONDS,
    }
    # JAX needs filelock (a dependency) for a capped cache, and fails every cache read without it
    if importlib.util.find_spec("filelock") is not None:
        settings["jax_compilation_cache_max_size"] = COMPILE_CACHE_BYTES
    _apply(settings)
    program_cache.configure(folder / PROGRAMS)
    return folder
