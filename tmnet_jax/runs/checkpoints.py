"""Orbax checkpoints of a stage: RUN/<stage>/checkpoints/<step>/ (the only code that reads or writes them).

Each checkpoint holds three items: `model` ({"params", "extra"}: all inference
needs), `train` ({"step", "opt_state", "rng"}) and `loader` (the data loader's
position, JSON). Inference restores `model` alone (`restore_model`), so it
needs neither optax nor the training code. Orbax writes a step to a temporary folder and renames
it when complete, so a kill at any moment leaves the earlier checkpoints intact;
the last `keep` are kept. Restoring takes an abstract target whose shardings say
where the arrays go, so a checkpoint written on N devices restores on M.

Damaged checkpoints. Once orbax has finished a step (checked at the next `save`, `wait` or
`close`: saves are asynchronous), the size and SHA-256 of every file of the step folder go to
<step>/checksums.json, written atomically; orbax ignores the extra file and deletes it with its
step. Restoring verifies the files it is about to read against it first, so a flipped bit in an
uncompressed array is caught rather than restored as wrong numbers. A step without checksums.json
(written before checksums, or by a process killed before its next save) is trusted when orbax
restores it without an error, and a writable instance then records its checksums. With step=None
a damaged step (mismatch, missing file, or any error while orbax reads it) is reported in one
warning and the next older one is tried; nothing of a damaged step is modified or deleted. A
writable instance moves the damaged steps it found to RUN/<stage>/damaged_checkpoints/<step>-<UTC
time>/ before its first save, so orbax neither counts them towards `keep` nor trips over their
step numbers.
"""

from __future__ import annotations

import datetime
import hashlib
import json
import logging
import os
import sys
import traceback
import warnings
from pathlib import Path
from typing import Any, Callable

import jax
import numpy as np
import orbax.checkpoint as ocp
from orbax.checkpoint.checkpoint_managers import preservation_policy

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json, file_digest
from tmnet_jax.runs.processes import wait_for_processes

logging.getLogger("absl").setLevel(logging.ERROR)  # orbax logs every save, and read-only opens, below that

CHECKSUMS = "checksums.json"  # in each step folder, next to orbax's items
DAMAGED = "damaged_checkpoints"  # RUN/<stage>/damaged_checkpoints/<step>-<UTC time>/: damaged steps, set aside
_ALGORITHM = "sha256"  # what fileio.file_digest computes; ~1.3 GB/s with SHA-NI, faster than blake2b here


class CheckpointError(TmnetError):
    """A checkpoint folder that is missing or cannot be restored."""


def _is_ours(name: str) -> bool:
    """checksums.json and atomic_write_json's temporaries of it (a kill can leave one behind)."""
    return name == CHECKSUMS or (name.startswith(f".{CHECKSUMS}.") and name.endswith(".tmp"))


def step_files(folder: str | Path) -> list[str]:
    """Every file of a step folder but checksums.json, as sorted paths relative to it ("model/_METADATA")."""
    folder = Path(folder)
    out = []
    for root, _, names in os.walk(folder):
        for name in names:
            path = Path(root) / name
            if path.is_file() and not (path.parent == folder and _is_ours(name)):
                out.append(path.relative_to(folder).as_posix())
    return sorted(out)


def write_checksums(folder: str | Path) -> None:
    """Record the size and SHA-256 of every file of a finished step folder in <folder>/checksums.json."""
    folder = Path(folder)
    files = {
        rel: {"size": (folder / rel).stat().st_size, _ALGORITHM: file_digest(folder / rel)}
        for rel in step_files(folder)
    }
    atomic_write_json(folder / CHECKSUMS, {"format": 1, "algorithm": _ALGORITHM, "files": files})


def verify_checksums(folder: str | Path, items: tuple[str, ...] | None = None) -> str | None:
    """Why a step folder's files differ from its checksums.json (one phrase), None when they match or
    when there is no checksums.json. items: check only these items' files (and the step's own files)."""
    folder = Path(folder)
    record_path = folder / CHECKSUMS
    if not record_path.exists():
        return None
    try:
        record = json.loads(record_path.read_text())
        files = record["files"]
        algorithm = record.get("algorithm", _ALGORITHM)
        if algorithm not in hashlib.algorithms_available:
            return f"{CHECKSUMS} names an unknown hash {algorithm!r}"
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return f"{CHECKSUMS} unreadable ({type(exc).__name__}: {exc})"
    for rel, expected in sorted(files.items()):
        if items is not None and "/" in rel and rel.split("/", 1)[0] not in items:
            continue
        path = folder / rel
        try:
            size = path.stat().st_size
            if size != expected["size"]:
                return f"{rel} is {size} bytes, {expected['size']} when saved"
            with open(path, "rb") as fh:
                if hashlib.file_digest(fh, algorithm).hexdigest() != expected[algorithm]:
                    return f"{rel} does not match its checksum"
        except FileNotFoundError:
            return f"{rel} is missing"
        except OSError as exc:
            return f"{rel} unreadable ({exc})"
        except (KeyError, TypeError):
            return f"{CHECKSUMS} unreadable (bad entry for {rel})"
    return None


def _describe(exc: BaseException) -> str:
    """One short line for an exception: the innermost cause's type and first line (tensorstore's
    outer messages are a page of spec; the cause says what is wrong)."""
    seen = [exc]
    while (nxt := seen[-1].__cause__ or seen[-1].__context__) is not None and nxt not in seen and len(seen) < 20:
        seen.append(nxt)
    inner = seen[-1]
    text = " ".join(str(inner).split("\n", 1)[0].split())
    if len(text) > 240:
        text = text[:237] + "..."
    return f"{type(inner).__name__}: {text}" if text else type(inner).__name__


_QUIET_DROPPED_READS = False


def _dropped_read(unraisable) -> bool:
    """Whether an unraisable exception is the debris of a failed orbax read (see `_quiet_dropped_reads`)."""
    code = getattr(unraisable.object, "cr_code", None)
    if code is not None:
        return code.co_name == "_read_array_index_and_device_put" and "orbax" in code.co_filename
    exc = unraisable.exc_value
    return (
        isinstance(exc, RuntimeError)
        and str(exc) == "Event loop is closed"
        and any(frame.name == "call_soon_threadsafe" for frame in traceback.extract_tb(unraisable.exc_traceback))
    )


def _quiet_dropped_reads() -> None:
    """Keep the debris of a failed orbax read off stderr, after the failure was handled. orbax (0.12) wraps each
    shard read in `except BaseException: raise Exception(...)`: when one read of a damaged checkpoint fails,
    the dropped reads of the others turn their GeneratorExit into an Exception whenever Python collects them,
    tensorstore reads still in flight call back into orbax's event loop after it closed, and asyncio logs the
    failed reads nobody awaited; Python prints each with a traceback and a page of tensorstore spec. Installed
    at the first failed read; every other unraisable exception and asyncio record passes."""
    global _QUIET_DROPPED_READS
    if _QUIET_DROPPED_READS:
        return
    previous = sys.unraisablehook

    def hook(unraisable) -> None:
        if not _dropped_read(unraisable):
            previous(unraisable)

    sys.unraisablehook = hook
    logging.getLogger("asyncio").addFilter(_DroppedReadTasks())
    _QUIET_DROPPED_READS = True


class _DroppedReadTasks(logging.Filter):
    """Drops asyncio's "Task exception was never retrieved" records of orbax's dropped shard reads."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not (
            message.startswith("Task exception was never retrieved") and "_read_array_index_and_device_put" in message
        )


class Checkpoints:
    """Save / restore the checkpoints of one stage. keep: the last K checkpoints are kept."""

    def __init__(self, directory: str | Path, keep: int = 3, read_only: bool = False):
        self.directory = Path(directory).resolve()
        self.read_only = read_only
        if read_only and not self.directory.is_dir():
            raise CheckpointError(f"{self.directory}: no checkpoints (train this stage first)")
        options = ocp.CheckpointManagerOptions(
            preservation_policy=preservation_policy.LatestN(max(int(keep), 1)),
            cleanup_tmp_directories=not read_only,
            read_only=read_only,
            create=not read_only,
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("model", "train", "loader"))
        self._pending: list[int] = []  # saved steps whose checksums are not written yet
        self._damaged: dict[int, str] = {}  # step -> why, found by a restore and not set aside yet
        self._lead = jax.process_index() == 0

    @property
    def damaged_directory(self) -> Path:
        """RUN/<stage>/damaged_checkpoints: where a writable instance moves the damaged steps it found."""
        return self.directory.parent / DAMAGED

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step (not one a restore found damaged), None when there is none."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def all_steps(self) -> list[int]:
        """Steps of every complete checkpoint, oldest first, less those a restore found damaged."""
        return [s for s in self._manager.all_steps() if s not in self._damaged]

    def save(self, model: dict[str, Any], train: dict[str, Any], loader_state: dict[str, Any], step: int) -> None:
        """Start writing checkpoint `step` (asynchronously; `wait()` to finish). model: {"params", "extra"};
        train: {"step", "opt_state", "rng"}; loader_state: JSON-ready. Finishes the previous save (and its
        checksums) first; damaged steps a restore found, and a damaged folder of `step`, are set aside."""
        step = int(step)
        self._finish()
        self._set_aside(step)
        args = ocp.args.Composite(
            model=ocp.args.StandardSave(model),
            train=ocp.args.StandardSave(train),
            loader=ocp.args.JsonSave(loader_state),
        )
        self._manager.save(step, args=args, force=True)
        if not self.read_only:
            self._pending.append(step)

    def wait(self) -> None:
        """Block until pending saves are on disk, with their checksums."""
        self._finish()

    def _finish(self) -> None:
        pending, self._pending = self._pending, []
        self._manager.wait_until_finished()  # raises if a save failed: no checksums for it then
        if self._lead:
            for step in pending:
                folder = self.directory / str(step)
                if folder.is_dir():  # not when `keep` removed it already
                    write_checksums(folder)

    def _set_aside(self, step: int) -> None:
        """Move the damaged steps found by restores, and the folder of `step` when it exists and is damaged,
        to damaged_checkpoints/ (a warning names the new place). With several processes the first moves them,
        and every process re-reads the steps after a barrier (all found the same damage in their restores)."""
        if self.read_only:
            return
        damaged = dict(self._damaged)
        if step not in damaged and step in self._manager.all_steps():
            folder = self.directory / str(step)
            reason = verify_checksums(folder)
            if reason is None:
                raise CheckpointError(f"{folder}: a checkpoint of step {step} already exists")
            damaged[step] = reason
        if not damaged:
            return
        for s, reason in sorted(damaged.items()):
            source = self.directory / str(s)
            if self._lead and source.exists():
                stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%SZ")
                target, n = self.damaged_directory / f"{s}-{stamp}", 1
                while target.exists():
                    target, n = self.damaged_directory / f"{s}-{stamp}-{n}", n + 1
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(source, target)  # a rename: the damaged files stay byte for byte as they were
                warnings.warn(f"{source}: damaged checkpoint ({reason}) moved to {target}", stacklevel=3)
            self._damaged.pop(s, None)
        wait_for_processes("damaged checkpoints set aside")
        self._manager.reload()

    def _candidates(self, step: int | None) -> list[int]:
        if step is None:
            steps = self.all_steps()
            if not steps and not self._damaged:
                raise CheckpointError(f"{self.directory}: no checkpoint")
            return steps[::-1]
        if int(step) not in self._manager.all_steps():
            raise CheckpointError(f"{self.directory}: no checkpoint at step {int(step)}")
        return [int(step)]

    def _first_intact(self, step: int | None, items: tuple[str, ...] | None, read: Callable[[int], Any]):
        """(read(s), s) of `step`, or with step=None of the newest step that verifies and reads; one warning
        per damaged step, CheckpointError when none is left."""
        candidates = self._candidates(step)
        for i, s in enumerate(candidates):
            folder = self.directory / str(s)
            reason = verify_checksums(folder, items)
            if reason is None:
                try:
                    return read(s), s
                except Exception as exc:  # orbax and tensorstore raise many types for damaged files: all are damage
                    _quiet_dropped_reads()
                    verified = (folder / CHECKSUMS).exists()
                    reason = _describe(exc) + (" although the files match their checksums" if verified else "")
            if step is not None:
                raise CheckpointError(f"{folder}: damaged checkpoint ({reason})")
            self._damaged[s] = reason
            after = f"trying step {candidates[i + 1]}" if i + 1 < len(candidates) else "no older checkpoint"
            warnings.warn(f"{folder}: damaged checkpoint ({reason}); {after}", stacklevel=3)
        listed = "; ".join(f"step {s}: {r}" for s, r in sorted(self._damaged.items(), reverse=True))
        raise CheckpointError(
            f"{self.directory}: every checkpoint is damaged ({listed}); move the folder aside to train this stage "
            "from the start"
        )

    def restore(
        self, model_target: dict[str, Any], train_target: dict[str, Any], step: int | None = None
    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], int]:
        """(model, train, loader state, step) of checkpoint `step` (default: the newest intact one, with a
        warning per damaged newer one) into the abstract targets (ShapeDtypeStructs with shardings, laid out
        like `save`'s items). CheckpointError when `step` is damaged, or with step=None when all are.
        A writable instance records the checksums of a step that has none once it restored (a kill between a
        save and the next one leaves the newest step without them): from then on its files are checked too."""
        args = ocp.args.Composite(
            model=ocp.args.StandardRestore(model_target),
            train=ocp.args.StandardRestore(train_target),
            loader=ocp.args.JsonRestore(),
        )
        out, step = self._first_intact(step, None, lambda s: self._manager.restore(s, args=args))
        folder = self.directory / str(step)
        if not self.read_only and self._lead and not (folder / CHECKSUMS).exists():
            write_checksums(folder)
        return out["model"], out["train"], dict(out["loader"]), step

    def restore_model(self, params_target, extra_target, step: int | None = None) -> tuple[Any, Any, int]:
        """(params, extra, step) only: for inference, without reading the optimizer state (only the `model`
        item's files are verified). Falls back like `restore`."""
        args = ocp.args.Composite(model=ocp.args.StandardRestore({"params": params_target, "extra": extra_target}))
        out, step = self._first_intact(step, ("model",), lambda s: self._manager.restore(s, args=args))
        return out["model"]["params"], out["model"]["extra"], step

    def read_model_item(self, step: int | None = None) -> tuple[Any, int]:
        """(the `model` item as saved: {"params", "extra"} of host arrays, step) of checkpoint `step` (default:
        the newest intact one), without a target: for copying a checkpoint (`tmnet_jax.runs.export`)."""
        args = ocp.args.Composite(model=ocp.args.StandardRestore())
        out, step = self._first_intact(step, ("model",), lambda s: self._manager.restore(s, args=args))
        return jax.tree.map(np.asarray, out["model"]), step

    def save_model_only(self, model: dict[str, Any], step: int) -> None:
        """Write checkpoint `step` with the `model` item alone ({"params", "extra"}), and its checksums: a
        stage for inference only (restore_model reads it; `restore` and so training cannot resume from it)."""
        self._set_aside(int(step))
        self._manager.save(int(step), args=ocp.args.Composite(model=ocp.args.StandardSave(model)), force=True)
        self._pending.append(int(step))
        self._finish()

    def close(self) -> None:
        """Finish pending saves (and their checksums), then release orbax's manager."""
        try:
            self._finish()
        finally:
            self._manager.close()
