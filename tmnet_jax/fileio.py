"""Files on disk: atomic writes (a crash or kill never leaves a half-written file) that respect the
umask, checksums, and the lock that keeps two processes from writing one folder."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from tmnet_jax.errors import TmnetError

_UMASK: int | None = None
_UMASK_LOCK = threading.Lock()


def umask() -> int:
    """The process umask (read once; os.umask can only be read by setting it, which races with other threads)."""
    global _UMASK
    with _UMASK_LOCK:
        if _UMASK is None:
            _UMASK = os.umask(0o022)
            os.umask(_UMASK)
        return _UMASK


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write a file atomically (temporary file in the same folder, then rename), with the permissions a plain
    `open(path, "w")` would give (0666 less the umask; mkstemp alone would make it 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~umask())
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


def finite_json(obj: Any) -> Any:
    """`obj` with every NaN / infinite float replaced by None, so it dumps as strict JSON (null)."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: finite_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_json(v) for v in obj]
    return obj


def dumps_json(obj: Any) -> str:
    """Indented strict JSON (non-finite floats as null) of an object."""
    return json.dumps(finite_json(obj), indent=2, allow_nan=False)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write an object as indented strict JSON (non-finite floats as null) atomically."""
    atomic_write_text(path, dumps_json(obj) + "\n")


# CPython 3.11 (before 3.11.8) corrupts its AST recursion counter when two threads run
# ast.parse at once (gh-106905: "AST constructor recursion depth mismatch"); NumPy parses
# every .npy header with ast.literal_eval, and the loaders read in worker threads.
NPZ_LOCK = threading.Lock()


class DamagedFileError(TmnetError):
    """A file that exists but cannot be read back (truncated, bit-flipped, of another format)."""


def read_npz(path: str | os.PathLike, keys: list[str] | None = None) -> dict:
    """The arrays of an .npz file (all, or `keys`) as a dict, read without pickle; thread-safe. Every array
    read is checked against its zip CRC-32; DamagedFileError naming the file when it is missing, damaged or
    lacks a key."""
    import zipfile
    import zlib

    import numpy as np

    try:
        with NPZ_LOCK, np.load(Path(path), allow_pickle=False) as data:
            return {k: data[k] for k in (data.files if keys is None else keys)}
    except KeyError as exc:
        raise DamagedFileError(f"{path}: no array {exc}") from None
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
        raise DamagedFileError(f"{path}: cannot read ({type(exc).__name__}: {exc})") from None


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
        tmp.chmod(0o777 & ~umask())  # mkdtemp makes it 0700
        yield tmp
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def file_digest(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes, as hex."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


class FolderBusyError(TmnetError):
    """Another process holds the lock of a folder this process wants to write."""


class FolderLock:
    """An exclusive lock on FOLDER/.tmnet.lock (flock: released by the kernel when the process ends, even on
    kill -9), so a second process writing the same data set or run folder stops with FolderBusyError
    instead of interleaving files. Use as a context manager; re-entrant within one process."""

    NAME = ".tmnet.lock"
    _held: dict[str, list[int]] = {}  # resolved folder -> [depth, file descriptor]
    _held_lock = threading.Lock()

    def __init__(self, folder: str | os.PathLike, what: str = "folder"):
        self.folder = Path(folder)
        self.what = what

    def __enter__(self) -> FolderLock:
        import fcntl

        self.folder.mkdir(parents=True, exist_ok=True)
        key = str(self.folder.resolve())
        with self._held_lock:
            if key in self._held:  # this process already holds it (a stage inside `train all`)
                self._held[key][0] += 1
                return self
            path = self.folder / self.NAME
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
                os.close(fd)
                raise FolderBusyError(
                    f"{self.folder}: another tmnet process (pid {holder}) is writing this {self.what}; wait for it "
                    "to finish or use another folder"
                ) from None
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
            self._held[key] = [1, fd]
        return self

    def __exit__(self, *exc) -> None:
        key = str(self.folder.resolve())
        with self._held_lock:
            self._held[key][0] -= 1
            if self._held[key][0] == 0:
                os.close(self._held.pop(key)[1])  # closing releases the flock
