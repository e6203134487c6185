"""Atomic file writes: a crash or kill never leaves a half-written file."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tmnet_jax.errors import TmnetError


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write a file atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write UTF-8 text atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def read_json(path: str | os.PathLike, missing: str, error: type[Exception] = TmnetError) -> Any:
    """The parsed JSON of a file; `error` with one line naming the file when it is absent (`missing` says why
    and what to do) or not valid JSON."""
    path = Path(path)
    if not path.exists():
        raise error(f"{path}: {missing}")
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{path}: not valid JSON ({exc})") from None


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write an object as indented JSON atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2) + "\n")


# CPython 3.11 (before 3.11.8) corrupts its AST recursion counter when two threads run
# ast.parse at once (gh-106905: "AST constructor recursion depth mismatch"); NumPy parses
# every .npy header with ast.literal_eval, and the loaders read in worker threads.
NPZ_LOCK = threading.Lock()


def read_npz(path: str | os.PathLike, keys: list[str] | None = None) -> dict:
    """The arrays of an .npz file (all, or `keys`) as a dict, read without pickle; thread-safe."""
    import numpy as np

    with NPZ_LOCK, np.load(Path(path), allow_pickle=False) as data:
        return {k: data[k] for k in (data.files if keys is None else keys)}


def atomic_write_npz(path: str | os.PathLike, **arrays) -> None:
    """Write NumPy arrays as a compressed .npz atomically (no pickled objects)."""
    import io

    import numpy as np

    buffer = io.BytesIO()
    np.savez_compressed(buffer, **arrays)
    atomic_write_bytes(path, buffer.getvalue())


@contextmanager
def atomic_folder(final: str | os.PathLike):
    """Build a folder in a hidden temporary sibling and rename it to `final` on success.

    Yields the temporary folder's Path. An existing `final` is replaced; on an
    exception the temporary folder is removed and `final` is left as it was.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=final.parent))
    try:
        yield tmp
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
