"""The review page of an import (`--review`): every imported shape with its parts coloured and named, so that a
person can check the labels at a glance and write corrections into a labels file the next import honours.

At import time `render_review_image` draws each labelled model into RAW/.review/<shape>.png: its parts in their
label colours from the front-left and the back-right, and its pieces in distinct colours (the numbers p00, p01,
... of labels.json). `write_review_page` then writes RAW/review.html over every shape folder holding a
labels.json: per shape the image, the legend of parts, and a menu per piece to rename it or a box to skip the
shape; its button downloads labels.json with every correction so far (those the import already applied and
the new ones), to pass as `--labels-from` to the next import.
"""

from __future__ import annotations

import html
import json
from pathlib import Path

import numpy as np

from tmnet_jax.fileio import atomic_write_text
from tmnet_jax.geometry.cameras import orbit_camera
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.part_colors import label_color
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import contact_sheet, render, unit_cube_normalization
from tmnet_jax.geometry.textured import TexturedMesh

REVIEW_DIR = ".review"  # hidden: prepare and the listings of RAW skip it
# Distinct colours for the pieces of one shape (RGB in [0, 1]), cycled when a shape has more.
PIECE_COLORS = np.array(
    [
        [0.90, 0.10, 0.10], [0.10, 0.45, 0.90], [0.10, 0.75, 0.20], [0.95, 0.75, 0.05], [0.60, 0.20, 0.80],
        [0.95, 0.45, 0.05], [0.20, 0.20, 0.20], [0.05, 0.80, 0.80], [0.90, 0.50, 0.70], [0.55, 0.55, 0.10],
        [0.35, 0.35, 1.00], [0.60, 0.30, 0.15], [0.00, 0.50, 0.45], [0.75, 0.75, 0.75], [0.50, 0.00, 0.20],
        [0.70, 0.90, 0.30],
    ]
)  # fmt: skip
VIEWS = ((35.0, 20.0), (215.0, 20.0), (35.0, 20.0))  # (azimuth, elevation) degrees: parts, parts, pieces


def piece_color(index: int) -> tuple[float, float, float, float]:
    """The review colour (RGBA in [0, 1]) of piece `index`."""
    return (*PIECE_COLORS[index % len(PIECE_COLORS)], 1.0)


def render_review_image(
    pieces: list[TexturedMesh], parts: dict[str, list[int]], path: str | Path, size: int = 220
) -> None:
    """Write the review image of one model to `path`: three (size, size) renders side by side (parts from the
    front-left, parts from the back-right, pieces from the front-left). parts: {part name: piece indices}."""
    part_of = {i: name for name, indices in parts.items() for i in indices}
    by_part = [TexturedMesh.plain(p.mesh, label_color(part_of[i])) for i, p in enumerate(pieces)]
    by_piece = [TexturedMesh.plain(p.mesh, piece_color(i)) for i, p in enumerate(pieces)]
    norm = unit_cube_normalization(np.concatenate([p.vertices for p in pieces]))
    tiles = [
        render(meshes, orbit_camera(azimuth, elevation, 2.4), size, normalization=norm)
        for meshes, (azimuth, elevation) in zip((by_part, by_part, by_piece), VIEWS)
    ]
    save_png(path, contact_sheet(tiles, columns=3))


def _hex(rgba) -> str:
    return "#" + "".join(f"{round(255 * c):02x}" for c in rgba[:3])


def _card(folder: Path, labels: dict, part_names: tuple[str, ...]) -> str:
    name = folder.name
    parts = labels["parts"]
    part_of = {i: part for part, indices in parts.items() for i in indices}
    corrections = labels.get("corrections") or {}
    rows = []
    for i in range(labels["pieces"]):
        rule = part_of.get(i, "")
        options = "".join(f'<option value="{p}"{" selected" if p == rule else ""}>{p}</option>' for p in part_names)
        rows.append(
            f'<tr><td><span class="sw" style="background:{_hex(piece_color(i))}"></span>p{i:02d}</td>'
            f'<td><select data-piece="p{i:02d}" data-rule="{html.escape(rule)}">{options}</select></td></tr>'
        )
    legend = " ".join(
        f'<span class="sw" style="background:{_hex(label_color(part))}"></span>{html.escape(part)}'
        for part in sorted(parts, key=lambda p: part_names.index(p) if p in part_names else len(part_names))
    )
    image = f"{REVIEW_DIR}/{name}.png"
    picture = (
        f'<img src="{html.escape(image)}" alt="{html.escape(name)}">'
        if (folder.parent / image).is_file()
        else "<p>(no image: imported without --review)</p>"
    )
    how = html.escape(labels.get("method", "rules")) + (", cut" if labels.get("segmented") else "")
    source = json.dumps(corrections)
    return (
        f'<section class="shape" data-shape="{html.escape(name)}" data-corrections="{html.escape(source)}">'
        f"<h2>{html.escape(name)} <small>{how}</small></h2>{picture}<p class='legend'>{legend}</p>"
        f"<details><summary>pieces ({labels['pieces']})</summary><table>{''.join(rows)}</table></details>"
        f'<label><input type="checkbox" class="skip"> skip this shape</label></section>'
    )


SCRIPT = """
function corrections() {
  const out = {};
  for (const card of document.querySelectorAll('section.shape')) {
    const name = card.dataset.shape;
    if (card.querySelector('input.skip').checked) { out[name] = 'skip'; continue; }
    const fix = JSON.parse(card.dataset.corrections);
    for (const select of card.querySelectorAll('select')) {
      const piece = select.dataset.piece;
      if (select.value !== select.dataset.rule) fix[piece] = select.value;
    }
    if (Object.keys(fix).length) out[name] = fix;
  }
  return out;
}
function update() {
  const n = Object.keys(corrections()).length;
  document.getElementById('count').textContent = n + ' shape(s) corrected or skipped';
}
function download() {
  const blob = new Blob([JSON.stringify(corrections(), null, 2) + '\\n'], {type: 'application/json'});
  const a = document.createElement('a');
  a.href = URL.createObjectURL(blob); a.download = 'labels.json'; a.click();
}
document.addEventListener('change', update);
document.addEventListener('DOMContentLoaded', update);
"""

STYLE = """
body { font: 14px system-ui, sans-serif; margin: 1em; }
header { position: sticky; top: 0; background: #fff; padding: .5em 0; border-bottom: 1px solid #ccc; }
main { display: grid; grid-template-columns: repeat(auto-fill, minmax(680px, 1fr)); gap: 1em; }
section.shape { border: 1px solid #ddd; padding: .5em; }
h2 { font-size: 15px; margin: 0 0 .3em; } small { color: #666; font-weight: normal; }
.sw { display: inline-block; width: .9em; height: .9em; margin: 0 .25em 0 .6em; vertical-align: -1px; }
img { max-width: 100%; } table { border-collapse: collapse; } td { padding: 0 .5em; }
"""


def write_review_page(raw: str | Path, category: str, title: str | None = None) -> Path:
    """Write RAW/review.html over every shape folder of RAW holding a labels.json of `category`; returns its path."""
    raw = Path(raw)
    part_names = get_category(category).parts
    cards = []
    for folder in sorted(p for p in raw.iterdir() if p.is_dir() and (p / "labels.json").is_file()):
        labels = json.loads((folder / "labels.json").read_text())
        if labels.get("category") == category and "pieces" in labels:
            cards.append(_card(folder, labels, part_names))
    heading = html.escape(title or f"Review of the {category}s in {raw.name}")
    page = (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{heading}</title><style>{STYLE}</style>"
        f"<script>{SCRIPT}</script></head><body><header><h1>{heading}</h1>"
        f"<p>{len(cards)} shapes. Each image: parts from the front-left and the back-right, then the pieces "
        "(open <i>pieces</i> to rename one). Download the corrections and pass them to the next import as "
        "<code>--labels-from labels.json</code>.</p>"
        '<button onclick="download()">Download labels.json</button> <span id="count"></span></header>'
        f"<main>{''.join(cards)}</main></body></html>\n"
    )
    path = raw / "review.html"
    atomic_write_text(path, page)
    return path
