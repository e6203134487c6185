"""Orbax checkpoints of a stage: RUN/<stage>/checkpoints/<step>/ (the only code that reads or writes them).

Each checkpoint holds three items: `model` ({"params", "extra"}: all inference
needs), `train` ({"step", "opt_state", "rng"}) and `loader` (the data loader's
position, JSON). Inference restores `model` alone (`restore_model`), so it
needs neither optax nor the training code. Orbax writes a step to a temporary folder and renames
it when complete, so a kill at any moment leaves the earlier checkpoints intact;
the last `keep` are kept. Restoring takes an abstract target whose shardings say
where the arrays go, so a checkpoint written on N devices restores on M.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import orbax.checkpoint as ocp
from orbax.checkpoint.checkpoint_managers import preservation_policy

from tmnet_jax.errors import TmnetError

logging.getLogger("absl").setLevel(logging.ERROR)  # orbax logs every save, and read-only opens, below that


class CheckpointError(TmnetError):
    """A checkpoint folder that is missing or cannot be restored."""


class Checkpoints:
    """Save / restore the checkpoints of one stage. keep: the last K checkpoints are kept."""

    def __init__(self, directory: str | Path, keep: int = 3, read_only: bool = False):
        self.directory = Path(directory).resolve()
        if read_only and not self.directory.is_dir():
            raise CheckpointError(f"{self.directory}: no checkpoints (train this stage first)")
        options = ocp.CheckpointManagerOptions(
            preservation_policy=preservation_policy.LatestN(max(int(keep), 1)),
            cleanup_tmp_directories=not read_only,
            read_only=read_only,
            create=not read_only,
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options, item_names=("model", "train", "loader"))

    def latest_step(self) -> int | None:
        """The newest complete checkpoint's step, None when there is none."""
        return self._manager.latest_step()

    def all_steps(self) -> list[int]:
        """Steps of every complete checkpoint, oldest first."""
        return list(self._manager.all_steps())

    def save(self, model: dict[str, Any], train: dict[str, Any], loader_state: dict[str, Any], step: int) -> None:
        """Start writing checkpoint `step` (asynchronously; `wait()` to finish). model: {"params", "extra"};
        train: {"step", "opt_state", "rng"}; loader_state: JSON-ready."""
        args = ocp.args.Composite(
            model=ocp.args.StandardSave(model),
            train=ocp.args.StandardSave(train),
            loader=ocp.args.JsonSave(loader_state),
        )
        self._manager.save(int(step), args=args, force=True)

    def wait(self) -> None:
        """Block until pending saves are on disk."""
        self._manager.wait_until_finished()

    def _step(self, step: int | None) -> int:
        step = self.latest_step() if step is None else int(step)
        if step is None or step not in self.all_steps():
            raise CheckpointError(f"{self.directory}: no checkpoint" + ("" if step is None else f" at step {step}"))
        return step

    def restore(
        self, model_target: dict[str, Any], train_target: dict[str, Any], step: int | None = None
    ) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any], int]:
        """(model, train, loader state, step) of checkpoint `step` (default: latest) into the abstract
        targets (ShapeDtypeStructs with shardings, laid out like `save`'s items)."""
        step = self._step(step)
        try:
            out = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    model=ocp.args.StandardRestore(model_target),
                    train=ocp.args.StandardRestore(train_target),
                    loader=ocp.args.JsonRestore(),
                ),
            )
        except (ValueError, KeyError, FileNotFoundError) as exc:
            raise CheckpointError(f"{self.directory / str(step)}: cannot restore ({exc})") from None
        return out["model"], out["train"], dict(out["loader"]), step

    def restore_model(self, params_target, extra_target, step: int | None = None) -> tuple[Any, Any, int]:
        """(params, extra, step) only: for inference, without reading the optimizer state."""
        step = self._step(step)
        try:
            out = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    model=ocp.args.StandardRestore({"params": params_target, "extra": extra_target})
                ),
            )
        except (ValueError, KeyError, FileNotFoundError) as exc:
            raise CheckpointError(f"{self.directory / str(step)}: cannot restore ({exc})") from None
        return out["model"]["params"], out["model"]["extra"], step

    def close(self) -> None:
        self._manager.close()
