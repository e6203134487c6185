"""Traced programs kept on disk (`jax.export`), next to the compilation cache: a second `tmnet` process that runs
the same program neither traces nor lowers it again, it reads it back and XLA's persistent cache supplies the
compiled code (`compile_cache.py`). Tracing and lowering the samplers are most of what a second `tmnet
generate` would otherwise spend before sampling (seconds; docs/benchmarks.md#start-up).

`run_program(fn, static, args)` is `jax.jit(fn, static_argnums=0)(static, *args)`, with the traced program
looked up under a key of everything it depends on:
- the source of this package (every .py file), the versions of jax and jaxlib, the backend and device kind;
- `describe(static)`: the static argument's repr, with the addresses of functions in it removed (Flax
  graphdefs name the functions their modules call);
- the arguments' tree structure, shapes and dtypes.

A key that is not on disk is traced once, exported and written (atomically); a file that cannot be read back
is traced again and replaced. Entries are small (StableHLO without weights, which are arguments); the newest
MAX_ENTRIES are kept. Off
(plain `jax.jit`) unless `configure(folder)` named a folder: `tmnet` does, with the compilation cache. The module
imports JAX only when a program runs, so that configuring it keeps `tmnet --help` fast.
"""

from __future__ import annotations

import hashlib
import re
import warnings
from functools import lru_cache, wraps
from pathlib import Path
from typing import Any, Callable

from tmnet_jax.fileio import atomic_write_bytes

_FOLDER: list[Path | None] = [None]
_LOADED: dict[str, Callable] = {}
_ADDRESS = re.compile(r" at 0x[0-9a-fA-F]+")
SUFFIX = ".jaxexport"
MAX_ENTRIES = 256


def configure(folder: Path | None) -> None:
    """Keep traced programs in `folder` (None: off)."""
    _FOLDER[0] = None if folder is None else Path(folder)
    _LOADED.clear()


@lru_cache(maxsize=1)
def source_digest() -> str:
    """sha256 of every .py file of the package (relative path and bytes), in path order."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


@lru_cache(maxsize=64)  # a graphdef's repr takes milliseconds; its hash is cached by jax.jit's lookups anyway
def describe(static: Any) -> str:
    """repr(static) without the addresses of the functions it names (static: hashable)."""
    return _ADDRESS.sub("", repr(static))


def program_key(fn: Callable, static: Any, leaves: list, treedef) -> str:
    """The file name of fn's program for `static` and arguments with these leaves and tree structure."""
    import jax
    import jaxlib

    device = jax.devices()[0]
    avals = [(tuple(x.shape), str(x.dtype)) for x in leaves]
    parts = [
        source_digest(),
        jax.__version__,
        jaxlib.__version__,
        jax.default_backend(),
        device.device_kind,
        f"{fn.__module__}.{fn.__qualname__}",
        describe(static),
        str(treedef),
        repr(avals),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def _load(path: Path) -> Callable | None:
    import jax

    try:
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    except FileNotFoundError:
        return None
    except Exception as exc:  # a damaged or foreign file: traced again and replaced
        warnings.warn(f"{path}: unreadable traced program ({type(exc).__name__}); tracing it again", stacklevel=3)
        return None
    return jax.jit(exported.call)


def run_program(fn: Callable, static: Any, args: tuple) -> Any:
    """fn(static, *args) under jax.jit with `static` static, its traced program kept on disk (module docstring).
    fn must be a plain Python function (not jitted); its outputs a tree of tuples, lists, dicts and None."""
    import jax

    folder = _FOLDER[0]
    if folder is None:
        return _jitted(fn)(static, *args)
    leaves, treedef = jax.tree.flatten(args)
    key = program_key(fn, static, leaves, treedef)
    call = _LOADED.get(key)
    if call is None:
        path = folder / f"{key}{SUFFIX}"
        call = _load(path)
        if call is None:
            flat = jax.jit(lambda *xs: fn(static, *jax.tree.unflatten(treedef, xs)))
            try:
                exported = jax.export.export(flat)(*leaves)
                _store(path, bytes(exported.serialize()))
            except Exception as exc:  # a program export cannot hold: plain jit, every process traces it
                warnings.warn(f"{fn.__qualname__}: not kept on disk ({type(exc).__name__}: {exc})", stacklevel=2)
                call = flat
            else:
                call = jax.jit(exported.call)
        _LOADED[key] = call
    return call(*leaves)


def kept(fn: Callable) -> Callable:
    """Decorator: `kept(fn)(static, *args)` is `run_program(fn, static, args)` (as
    `jax.jit(fn, static_argnums=0)`, with the traced program kept on disk when the cache is on)."""

    @wraps(fn)
    def call(static, *args):
        return run_program(fn, static, args)

    return call


@lru_cache(maxsize=None)
def _jitted(fn: Callable) -> Callable:
    import jax

    return jax.jit(fn, static_argnums=0)


def _store(path: Path, data: bytes) -> None:
    """Write an entry, then drop the oldest beyond MAX_ENTRIES (programs of earlier source versions, mostly)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    entries = sorted(path.parent.glob(f"*{SUFFIX}"), key=lambda p: p.stat().st_mtime, reverse=True)
    for old in entries[MAX_ENTRIES:]:
        old.unlink(missing_ok=True)
