"""`tmnet info`'s text: the lines of a folder described by `tmnet_jax.pipeline.info.describe`."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tmnet_jax.errors import TmnetError
from tmnet_jax.pipeline.info import GALLERY, KINDS, is_number

LISTED_NAMES = 6  # result and shape names shown in the text before "..."


def _number(value) -> str:
    return str(value) if isinstance(value, int) else f"{value:.4g}"


def _names(names: list[str]) -> str:
    shown = ", ".join(names[:LISTED_NAMES])
    return shown + (f", ... ({len(names)} in all)" if len(names) > LISTED_NAMES else "")


def headline(info: dict[str, Any]) -> str:
    """One line saying what a described folder is (without its path)."""
    kind = info["kind"]
    if kind == "run":
        stages = [s for s in info["stages"] if not s.get("per_part")]
        done = sum(1 for s in stages if s.get("checkpoint_step") is not None)
        text = f"run folder: {info['category']}, l = {info['l']}, {done} of {len(stages)} stages with a checkpoint"
        return text + (", image-guided top priors" if info["image_guided"] else "")
    if kind == "dataset":
        splits = ", ".join(f"{n} {name}" for name, n in info["splits"].items())
        return f"prepared data set: {info['category']}, l = {info['l']}, {info['shapes']} shapes ({splits})"
    if kind == "raw":
        category = f"{info['category']} " if info["category"] else ""
        return f"raw shapes: {info['shapes']} {category}shapes"
    if kind == "results":
        text = f"results: {info['results']} {info['what'] or 'result folders'}"
        if info.get("shape"):
            text += f" of {Path(info['shape']).name}"
        if info.get("a") and info.get("b"):
            text += f" from {Path(info['a']).name} to {Path(info['b']).name}"
        return text + (f", from the run {info['run']}" if info["run"] else "")
    if kind == "demo":
        text = f"demo output: {info['category'] or 'category not recorded'}"
        if info.get("run"):
            text += f", the shipped run {info['run']}"
        if info["config"]:
            text += f", config {info['config']}"
        if is_number(info["total_seconds"]):
            text += f", {info['total_seconds']:.0f} s in all"
        return text
    raise TmnetError(f"unknown kind {kind!r}; expected one of {', '.join(KINDS)}")


def _stage_lines(stage: dict[str, Any], width: int) -> list[str]:
    name = stage["stage"].ljust(width)
    if stage.get("per_part"):
        status = "one TextureVAE per part (below)"
    elif stage.get("skipped"):
        status = f"skipped: {stage['skipped']}"
    elif not stage["started"]:
        status = "not started"
    else:
        step = stage["checkpoint_step"]
        status = f"{'no checkpoint' if step is None else step} / {stage['steps']} steps"
    if stage.get("imported"):
        status += f"; imported ({stage['imported'].get('source')} {stage['imported'].get('kind')})"
    lines = [f"    {name}  {status}"]
    numbers = stage.get("eval")
    if numbers:
        items = [f"{k} {_number(v)}" for k, v in numbers.items()]
        if stage.get("eval_step") is not None and stage.get("eval_step") != stage.get("checkpoint_step"):
            items.append(f"evaluated at step {stage['eval_step']}")
        lines += _wrapped(items, "      ")
    return lines


def _wrapped(items: list[str], indent: str, width: int = 120, separator: str = ", ") -> list[str]:
    """`items` joined by `separator` into lines of at most `width` characters (the first and every further line
    starting with `indent`), no item split across two lines."""
    lines: list[str] = []
    for item in items:
        if lines and len(lines[-1]) + len(separator) + len(item) <= width:
            lines[-1] += separator + item
        else:
            if lines:
                lines[-1] += separator.rstrip()
            lines.append(indent + item)
    return [line.rstrip() for line in lines]


def _run_lines(info: dict[str, Any]) -> list[str]:
    lines = []
    dataset = info["dataset"]
    if dataset is None:
        lines.append("  data set: not recorded (RUN/dataset.json is written when a stage trains)")
    else:
        where = "" if dataset["found"] else "; no longer there"
        lines.append(
            f"  data set: {dataset['root']} ({dataset['category']}, l = {dataset['l']}, {dataset['train']} train, "
            f"{dataset['test']} test; fingerprint {dataset['fingerprint']}{where})"
        )
    if info["seed_part"] is not None:
        guided = "yes" if info["image_guided"] else "no"
        lines.append(f"  seed part: {info['seed_part']}; image-guided top priors: {guided}")
    if info["stages"]:
        lines.append("  stages (newest checkpoint / configured steps; held-out numbers from eval.json):")
        width = max(len(s["stage"]) for s in info["stages"])
        for stage in info["stages"]:
            lines += _stage_lines(stage, width)
    if info["provenance"] is not None:
        lines.append("  provenance (provenance.json):")
        for key, value in info["provenance"].items():
            shown = value if isinstance(value, str) else json.dumps(value)
            if len(shown) > PROVENANCE_WIDTH:  # a long record (the run's whole eval.json): its start, --json has all
                shown = shown[: PROVENANCE_WIDTH - 30] + f"... ({len(shown)} characters; --json shows all)"
            lines.append(f"    {key}: {shown}")
    return lines


PROVENANCE_WIDTH = 300  # characters of one provenance entry in the text output


def info_lines(info: dict[str, Any]) -> list[str]:
    """The text of a description: "PATH: <headline>", then what is in the folder, indented."""
    lines = [f"{info['path']}: {headline(info)}"]
    kind = info["kind"]
    if kind == "run":
        lines += _run_lines(info)
    elif kind == "dataset":
        failed = "" if info["failed"] is None else f"; {info['failed']} failed (report.json)"
        lines.append(f"  {info['channels']} texture channels{failed}")
    elif kind == "raw":
        lines.append(f"  {_names(info['names'])}")
    elif kind == "results":
        lines.append(f"  {_names(info['names'])}")
        if info["gallery"]:
            lines.append(f"  gallery: {Path(info['path']) / GALLERY}")
    elif kind == "demo":
        if info["overrides"]:
            lines += _wrapped(["overrides:", *info["overrides"]], "  ", separator=" ")
        width = max((len(c["name"]) + 1 for c in info["children"]), default=0)
        for child in info["children"]:
            name = child["name"] + ("" if child["kind"] == "file" else "/")
            if child.get("info"):
                what = headline(child["info"])
            elif child["kind"] == "viewer":
                what = "the galleries' 3-D viewer script"
            else:
                what = child.get("what") or ("a file" if child["kind"] == "file" else "a folder tmnet did not write")
            lines.append(f"  {name.ljust(width)}  {what}")
    return lines
