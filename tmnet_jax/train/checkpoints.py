"""Orbax checkpoints of a stage: RUN/<stage>/checkpoints/<step>/.

Each checkpoint holds three items: `model` (params and extra variables: all
inference needs), `train` (step, optimizer state, RNG) and `loader` (the data
loader's position, JSON). Orbax writes a step to a temporary folder and renames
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
from tmnet_jax.train.state import TrainState

logging.getLogger("absl").setLevel(logging.ERROR)  # orbax logs every save, and read-only opens, below that


class CheckpointError(TmnetError):
    """A checkpoint folder that is missing or cannot be restored."""


class Checkpoints:
    """Save / restore TrainStates of one stage. keep: the last K checkpoints are kept."""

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
        return list(self._manager.all_steps())

    def save(self, state: TrainState, loader_state: dict[str, Any], step: int) -> None:
        """Start writing `state` as checkpoint `step` (asynchronously; `wait()` to finish)."""
        args = ocp.args.Composite(
            model=ocp.args.StandardSave({"params": state.params, "extra": state.extra}),
            train=ocp.args.StandardSave({"step": state.step, "opt_state": state.opt_state, "rng": state.rng}),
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

    def restore(self, target: TrainState, step: int | None = None) -> tuple[TrainState, dict[str, Any], int]:
        """(state, loader state, step) of checkpoint `step` (default: latest) into the
        abstract `target` (ShapeDtypeStructs with shardings)."""
        step = self._step(step)
        try:
            out = self._manager.restore(step, args=ocp.args.Composite(
                model=ocp.args.StandardRestore({"params": target.params, "extra": target.extra}),
                train=ocp.args.StandardRestore({"step": target.step, "opt_state": target.opt_state, "rng": target.rng}),
                loader=ocp.args.JsonRestore(),
            ))
        except (ValueError, KeyError, FileNotFoundError) as exc:
            raise CheckpointError(f"{self.directory / str(step)}: cannot restore ({exc})") from None
        model, train = out["model"], out["train"]
        state = TrainState(train["step"], model["params"], model["extra"], train["opt_state"], train["rng"])
        return state, dict(out["loader"]), step

    def restore_model(self, params_target, extra_target, step: int | None = None) -> tuple[Any, Any, int]:
        """(params, extra, step) only: for inference, without reading the optimizer state."""
        step = self._step(step)
        try:
            out = self._manager.restore(step, args=ocp.args.Composite(
                model=ocp.args.StandardRestore({"params": params_target, "extra": extra_target})))
        except (ValueError, KeyError, FileNotFoundError) as exc:
            raise CheckpointError(f"{self.directory / str(step)}: cannot restore ({exc})") from None
        return out["model"]["params"], out["model"]["extra"], step

    def close(self) -> None:
        self._manager.close()
