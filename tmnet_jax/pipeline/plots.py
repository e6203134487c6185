"""Training plots of a run (`tmnet plot`): every stage's logged metrics and its evaluation, as PNG and SVG.

One figure per stage (RUN/<stage>/metrics.jsonl, PartVAE groups as part_vae/<group>): a panel per logged
metric against the step, the raw values thin and an exponential moving average over them bold, on a log
scale where the values are positive and span more than a factor of 30 (losses that fall by orders of
magnitude); the stage's evaluation (RUN/<stage>/eval.json, its scalar numbers) is printed in the last panel.
Files: OUT/<stage>.png and .svg (a "/" of the stage name becomes "-"), OUT/index.html showing them.
"""

from __future__ import annotations

import html
import io
import json
import math
from pathlib import Path

import numpy as np

from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_bytes, atomic_write_text
from tmnet_jax.runs.layout import RunLayout
from tmnet_jax.runs.metrics import read_metrics

METRICS = "metrics.jsonl"
SKIPPED_KEYS = ("step",)
SMOOTHING = 0.8  # weight of the running average in the EMA (0: none)


def stage_metrics(workdir: str | Path) -> dict[str, list[dict]]:
    """{stage name: its metrics.jsonl records} of every stage of RUN that logged any, in name order."""
    root = Path(workdir)
    found = {p.parent.relative_to(root).as_posix(): read_metrics(p) for p in sorted(root.rglob(METRICS))}
    return {stage: records for stage, records in found.items() if records}


def series(records: list[dict]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{metric: (steps (n,), values (n,))} of a stage's records: every numeric key but the step, the records
    without a finite value for it left out."""
    keys = sorted({k for r in records for k, v in r.items() if k not in SKIPPED_KEYS and _number(v)})
    out = {}
    for key in keys:
        points = [(r["step"], r[key]) for r in records if _number(r.get(key)) and _number(r.get("step"))]
        if points:
            steps, values = zip(*points)
            out[key] = (np.asarray(steps, np.float64), np.asarray(values, np.float64))
    return out


def smoothed(values: np.ndarray, weight: float = SMOOTHING) -> np.ndarray:
    """Exponential moving average with bias correction (TensorBoard's smoothing): (n,) -> (n,)."""
    out, average = np.empty_like(values, dtype=np.float64), 0.0
    for i, v in enumerate(values):
        average = weight * average + (1.0 - weight) * v
        out[i] = average / (1.0 - weight ** (i + 1))
    return out


def stage_figure(stage: str, records: list[dict], evaluation: dict | None = None):
    """The matplotlib Figure of one stage: a panel per metric (line 0 the raw values, line 1 the smoothed
    ones) and, when given, the evaluation's scalars as text in an extra panel."""
    from matplotlib.figure import Figure

    data = series(records)
    panels = len(data) + (1 if evaluation else 0)
    columns = min(3, max(panels, 1))
    rows = max(1, math.ceil(panels / columns))
    figure = Figure(figsize=(4.2 * columns, 3.0 * rows), layout="constrained")
    figure.suptitle(stage)
    axes = figure.subplots(rows, columns, squeeze=False).ravel()
    for ax, (key, (steps, values)) in zip(axes, data.items()):
        ax.plot(steps, values, color="C0", alpha=0.35, linewidth=0.8, label="raw")
        ax.plot(steps, smoothed(values), color="C0", linewidth=1.8, label="smoothed")
        if values.min() > 0 and values.max() / values.min() > 30:
            ax.set_yscale("log")
        ax.set_title(key, fontsize=10)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
    if evaluation:
        ax = axes[len(data)]
        ax.axis("off")
        lines = [f"{k}: {_format(v)}" for k, v in evaluation.items() if _number(v)]
        ax.text(0.0, 1.0, "evaluation\n" + "\n".join(lines), va="top", family="monospace", fontsize=8)
    for ax in axes[panels:]:
        ax.axis("off")
    return figure


def plot_run(workdir: str | Path, out: str | Path | None = None) -> list[Path]:
    """Write the figure of every stage of RUN into OUT (default RUN/plots) as PNG and SVG, and OUT/index.html;
    returns the PNG paths. TmnetError when RUN has no metrics."""
    workdir = Path(workdir)
    if (why := RunLayout(workdir).not_a_run()) is not None:  # a demo's OUT: plot OUT/run, not every run inside
        raise TmnetError(why)
    stages = stage_metrics(workdir)
    if not stages:
        raise TmnetError(f"{workdir}: no stage has logged metrics ({METRICS}); is it a run folder?")
    out = Path(out) if out is not None else workdir / "plots"
    pngs = []
    for stage, records in stages.items():
        evaluation = _read_eval(workdir / stage / "eval.json")
        figure = stage_figure(stage, records, evaluation)
        stem = stage.replace("/", "-")
        for suffix in ("png", "svg"):
            buffer = io.BytesIO()
            figure.savefig(buffer, format=suffix, dpi=110)
            atomic_write_bytes(out / f"{stem}.{suffix}", buffer.getvalue())
        pngs.append(out / f"{stem}.png")
    cards = "".join(
        f'<figure><a href="{html.escape(p.with_suffix(".svg").name)}"><img src="{html.escape(p.name)}" '
        f'alt="{html.escape(p.stem)}"></a></figure>'
        for p in pngs
    )
    atomic_write_text(
        out / "index.html",
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>training plots: {html.escape(str(workdir))}'
        f"</title><style>body {{ font-family: sans-serif; }} img {{ max-width: 100%; }}</style></head><body>"
        f"<h1>training plots of {html.escape(str(workdir))}</h1>{cards}</body></html>\n",
    )
    return pngs


def _read_eval(path: Path) -> dict | None:
    """A stage's eval.json, flattened one level ({"a": {"b": 1}} -> {"a.b": 1}); None when missing or unreadable."""
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(report, dict):
        return None
    flat = {}
    for key, value in report.items():
        if isinstance(value, dict):
            flat |= {f"{key}.{k}": v for k, v in value.items()}
        else:
            flat[key] = value
    return flat


def _number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _format(value: float) -> str:
    return f"{value:.4g}"
