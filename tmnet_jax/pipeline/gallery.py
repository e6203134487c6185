"""A static HTML page showing every result of a generation (OUT/index.html).

Self-contained: relative links to each result's images and meshes, no scripts,
no external resources; opens from the file system in any browser.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Sequence

from tmnet_jax.fileio import atomic_write_text

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
.grid { display: flex; flex-wrap: wrap; gap: 14px; }
figure { margin: 0; width: 260px; }
figure img { width: 256px; height: 256px; border: 1px solid #ccc; background: #fff; }
figcaption { font-size: 12px; line-height: 1.4; }
figcaption a { margin-right: 0.6em; }
"""


def write_gallery(out: str | Path, title: str, items: Sequence[dict], notes: Sequence[str] = ()) -> Path:
    """Write OUT/index.html. items: {"name", "image" (relative path), "links": {label: relative path},
    "caption" (optional text)} per result, in order. Returns the page's path."""
    out = Path(out)
    cards = []
    for item in items:
        links = " ".join(f'<a href="{html.escape(path)}">{html.escape(label)}</a>' for label, path in item.get("links", {}).items())
        caption = html.escape(item.get("caption", ""))
        cards.append(f'<figure><a href="{html.escape(item["image"])}"><img src="{html.escape(item["image"])}" '
                     f'alt="{html.escape(item["name"])}"></a><figcaption><b>{html.escape(item["name"])}</b> {caption}<br>'
                     f"{links}</figcaption></figure>")
    paragraphs = "".join(f"<p>{html.escape(n)}</p>" for n in notes)
    page = (f"<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{html.escape(title)}</title>"
            f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>{paragraphs}"
            f"<div class=\"grid\">{''.join(cards)}</div></body></html>\n")
    path = out / "index.html"
    atomic_write_text(path, page)
    return path
