"""Training metrics: RUN/<stage>/metrics.jsonl (one JSON object per logged step, with
at least `step` and `loss`) and TensorBoard event files (tensorboardX; no TensorFlow).

On resume from a checkpoint at step k, lines logged after step k are dropped, so the
file reads as if the run had never been interrupted.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from tmnet_jax.fileio import atomic_write_text


def _clean(value):
    """JSON-safe scalar: floats stay floats, non-finite ones become null."""
    value = float(value)
    return value if math.isfinite(value) else None


def read_metrics(path: str | os.PathLike) -> list[dict]:
    """The records of a metrics.jsonl file (a torn last line from a kill is ignored)."""
    path = Path(path)
    if not path.exists():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            break
    return records


class MetricsWriter:
    """Appends metrics of a stage to `metrics.jsonl` and, with `tensorboard`, to event files in `tensorboard/`.

    resume_step: the step of the checkpoint a run resumes from; records after it are removed.
    """

    def __init__(self, stage_dir: str | os.PathLike, resume_step: int | None = None, tensorboard: bool = True):
        self.dir = Path(stage_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.path = self.dir / "metrics.jsonl"
        if resume_step is not None:
            kept = [r for r in read_metrics(self.path) if r["step"] <= resume_step]
            atomic_write_text(self.path, "".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))
        self._file = open(self.path, "a", encoding="utf-8")
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self._tb = SummaryWriter(
                str(self.dir / "tensorboard"), purge_step=resume_step + 1 if resume_step is not None else None
            )

    def write(self, step: int, metrics: dict[str, float]) -> None:
        """Log scalars for one step (must include "loss")."""
        if "loss" not in metrics:
            raise ValueError("metrics must include 'loss'")
        record = {"step": int(step), **{k: _clean(v) for k, v in metrics.items()}}
        self._file.write(json.dumps(record, allow_nan=False) + "\n")
        self._file.flush()
        if self._tb is not None:
            for key, value in metrics.items():
                self._tb.add_scalar(key, float(value), int(step))
            self._tb.flush()

    def close(self) -> None:
        self._file.close()
        if self._tb is not None:
            self._tb.close()

    def __enter__(self) -> "MetricsWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
