"""`tmnet eval meshes --reference GT PRED`: the Table 2 protocol on any method's output meshes.

Each shape of GT (a mesh file or a folder of mesh files, matched by name: a folder's
name, a file's stem) is compared with the shape of the same name in PRED by
`compare_to_reference` (alpha and colour SSIM, LPIPS with weights), so outputs of other
methods (SDM-NET, IM-NET, BSP-Net ...) are scored with the same renderer and lighting.
A shape missing from PRED or failing to load is skipped and listed. The JSON report is
rewritten after every shape; a second run with the same protocol resumes after the
shapes it already holds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tmnet_jax.data.shapes import is_shape, load_shape_meshes, shape_name, shapes_in
from tmnet_jax.errors import TmnetError
from tmnet_jax.eval.render_compare import PAPER_PROTOCOL, RenderProtocol, compare_to_reference, summarise
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.progress import Progress


def matching_shapes(folder: Path) -> dict[str, Path]:
    """{shape name: path} of the shapes directly in a folder."""
    return {shape_name(p): p for p in sorted(folder.iterdir()) if not p.name.startswith(".") and is_shape(p)}


def _resumed(json_out: Path | None, record: dict) -> list[dict]:
    """The rows of an earlier report with the same protocol (none when absent, damaged or different)."""
    if json_out is None or not json_out.exists():
        return []
    try:
        old = json.loads(json_out.read_text())
        return list(old["per_shape"]) if old.get("protocol") == record else []
    except (ValueError, UnicodeDecodeError, KeyError, TypeError, AttributeError):
        return []


def evaluate_meshes(
    reference: str | Path,
    predicted: str | Path,
    protocol: RenderProtocol = PAPER_PROTOCOL,
    lpips=None,
    json_out: str | Path | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Score the shapes of `predicted` against those of `reference` (see the module docstring). Returns
    {"shapes", "ssim_alpha", "ssim_color", "lpips", "protocol", "per_shape", "skipped"}."""
    reference, predicted = Path(reference), Path(predicted)
    if not predicted.is_dir():
        raise TmnetError(f"{predicted}: not a folder of predicted shapes")
    truth = {shape_name(p): p for p in shapes_in(reference)}
    found = matching_shapes(predicted)
    json_out = Path(json_out) if json_out is not None else None
    record = protocol.record(reference=str(reference.resolve()), predicted=str(predicted.resolve()))
    record["lpips"] = lpips is not None
    rows = _resumed(json_out, record)
    done = {r["shape"] for r in rows}
    skipped = [{"shape": n, "reason": f"no shape named {n!r} in {predicted}"} for n in truth if n not in found]
    todo = [n for n in truth if n in found and n not in done]
    bar = Progress(len(todo), label="meshes", enabled=progress)

    def report() -> dict[str, Any]:
        return summarise(rows) | {"protocol": record, "per_shape": rows, "skipped": skipped}

    for name in todo:
        try:
            row = compare_to_reference(load_shape_meshes(truth[name]), load_shape_meshes(found[name]), protocol, lpips)
            rows.append({"shape": name} | row)
        except TmnetError as exc:
            skipped.append({"shape": name, "reason": str(exc)})
        bar.update(1)
        if json_out is not None:
            atomic_write_json(json_out, report())
    bar.close()
    out = report()
    if json_out is not None:
        atomic_write_json(json_out, out)
    return out
