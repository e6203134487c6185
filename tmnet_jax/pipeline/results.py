"""The result writer: folder names, textured and geometry-only result folders, previews,
the gallery page (OUT/index.html) and OUT/summary.json of generate, texture, interpolate and demo.

A textured result OUT/<name>/ holds

    shape.glb                    the textured boxes (one material per part, alphaMode MASK)
    shape.obj, shape.mtl, *.png  the same as OBJ + MTL + RGBA atlases
    structure.json               the result's record (structure; "transparent": each part's fraction of
                                 transparent texels; "holes": each part's hole count (transparent components
                                 of its front patch); "texture_from": mirror partners that took their pair's texture)
    renders/view_NN.png          the 12 evaluation views; views.png: them as one sheet
    preview.png                  view PREVIEW_VIEW

and a geometry-only result OUT/<name>/ holds shape.obj (the assembled boxes), parts/<part>.obj,
structure.json and preview.png (a part-coloured render). Result folders are written atomically
(an existing one is replaced). The gallery is a static page with relative links; each textured result's
card opens its 3-D viewer page, viewer.html (see `viewer.py`; the viewer's script is in OUT/_viewer/).
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from tmnet_jax.fileio import atomic_folder, atomic_write_json, atomic_write_text
from tmnet_jax.geometry.export import export_glb, export_obj
from tmnet_jax.geometry.holes import count_distribution
from tmnet_jax.geometry.mesh_io import Mesh, save_mesh
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.render import contact_sheet, render, render_views, unit_cube_normalization, view_cameras
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.pipeline.labels import caption, label_color
from tmnet_jax.pipeline.viewer import install_assets, write_viewer

PREVIEW_VIEW = 1
SUMMARY = "summary.json"


def write_textured(folder: str | Path, result, views: int = 12, size: int = 256) -> list[np.ndarray]:
    """One textured result's folder (an `inference.TexturedShape`), written atomically (see the module
    docstring); returns its renders, (size, size, 3) uint8 per view."""
    parts: dict[str, TexturedMesh] = result.parts
    with atomic_folder(folder) as tmp:
        export_glb(parts, tmp / "shape.glb")
        export_obj(parts, tmp, stem="shape")
        atomic_write_json(tmp / "structure.json", result.record)
        images = render_views(list(parts.values()), views=views, size=size)
        (tmp / "renders").mkdir()
        for k, image in enumerate(images):
            save_png(tmp / "renders" / f"view_{k:02d}.png", image)
        save_png(tmp / "views.png", contact_sheet(images, columns=min(6, len(images))))
        save_png(tmp / "preview.png", images[preview_index(len(images))])
    return images


def preview_index(views: int) -> int:
    """Which of `views` renders is a result's preview."""
    return min(PREVIEW_VIEW, views - 1)


def part_meshes(sample, part_names: tuple[str, ...]) -> dict[str, TexturedMesh]:
    """Every present part of a GeneratedGeometry as a flat mesh in its label colour."""
    faces = sample.shape.box.faces
    return {
        part_names[i]: TexturedMesh.plain(
            Mesh(sample.shape.vertices[i], faces, part_names[i]), label_color(part_names[i])
        )
        for i in np.flatnonzero(sample.exists)
    }


def preview(sample, part_names: tuple[str, ...], size: int = 192, text: str = "") -> np.ndarray:
    """(size, size, 3) uint8 part-coloured render of an assembled GeneratedGeometry, captioned with `text`."""
    meshes = list(part_meshes(sample, part_names).values())
    norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
    image = render(meshes, view_cameras(12)[PREVIEW_VIEW], size, normalization=norm)
    return caption(image, text) if text else image


def write_geometry(
    folder: str | Path, sample, record: dict[str, Any], part_names: tuple[str, ...], size: int = 192
) -> np.ndarray:
    """One geometry-only result's folder (a GeneratedGeometry and its structure record), written
    atomically; returns its preview."""
    with atomic_folder(folder) as tmp:
        vertices, faces = sample.shape.merged()
        save_mesh(tmp / "shape.obj", vertices, faces)
        (tmp / "parts").mkdir()
        for i in np.flatnonzero(sample.exists):
            save_mesh(tmp / "parts" / f"{part_names[i]}.obj", sample.shape.vertices[i], sample.shape.box.faces)
        atomic_write_json(tmp / "structure.json", record)
        image = preview(sample, part_names, size)
        save_png(tmp / "preview.png", image)
    return image


def holes_summary(records: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Over results' records ("transparent": part -> fraction of transparent texels, "holes": part -> hole
    count): per part, how many results have a hole (`tmnet_jax.geometry.holes`), of how many, the hole-count
    distribution and the largest transparent fraction."""
    parts = sorted({p for r in records for p in r["transparent"]})
    out = {}
    for p in parts:
        counts = [r["holes"][p] for r in records if p in r["holes"]]
        out[p] = {
            "with_holes": sum(c > 0 for c in counts),
            "of": len(counts),
            "counts": count_distribution(counts)["counts"],
            "max_fraction": max(r["transparent"].get(p, 0.0) for r in records),
        }
    return out


def write_summary(out: str | Path, summary: dict[str, Any]) -> Path:
    """OUT/summary.json."""
    path = Path(out) / SUMMARY
    atomic_write_json(path, summary)
    return path


def gallery_item(name: str, text: str = "", section: str = "") -> dict:
    """The gallery card of a textured result folder OUT/[<section>/]<name>/."""
    prefix = f"{section}/" if section else ""
    return {
        "name": name,
        "image": f"{prefix}{name}/preview.png",
        "caption": text,
        "links": {
            "12 views": f"{prefix}{name}/views.png",
            "GLB": f"{prefix}{name}/shape.glb",
            "OBJ": f"{prefix}{name}/shape.obj",
        },
    }


_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #222; }
.grid { display: flex; flex-wrap: wrap; gap: 14px; }
figure { margin: 0; width: 260px; }
figure img { width: 256px; height: auto; border: 1px solid #ccc; background: #fff; }
figcaption { font-size: 12px; line-height: 1.4; }
figcaption a { margin-right: 0.6em; }
"""


def write_gallery(out: str | Path, title: str, items: Sequence[dict], notes: Sequence[str] = ()) -> Path:
    """Write OUT/index.html. items: {"name", "image" (relative path), "links": {label: relative path},
    "caption" (optional text)} per result, in order. An item whose "GLB" link names an existing shape.glb gets
    its 3-D viewer page (`viewer.write_viewer`, the viewer installed in OUT/_viewer/), and its card opens it.
    Returns the page's path."""
    out = Path(out)
    glbs = [out / item["links"]["GLB"] if "GLB" in item.get("links", {}) else None for item in items]
    glbs = [glb if glb is not None and glb.is_file() else None for glb in glbs]
    if any(glbs):
        install_assets(out)
    cards = []
    for item, glb in zip(items, glbs):
        if glb is not None:
            page = write_viewer(glb.parent, out, item["name"])
            item = item | {
                "target": page.relative_to(out).as_posix(),
                "links": {"3-D": page.relative_to(out).as_posix()} | item["links"],
            }
        links = " ".join(
            f'<a href="{html.escape(path)}">{html.escape(label)}</a>' for label, path in item.get("links", {}).items()
        )
        text = html.escape(item.get("caption", ""))
        target, image = html.escape(item.get("target", item["image"])), html.escape(item["image"])
        cards.append(
            f'<figure><a href="{target}"><img src="{image}" '
            f'alt="{html.escape(item["name"])}"></a><figcaption><b>{html.escape(item["name"])}</b> {text}<br>'
            f"{links}</figcaption></figure>"
        )
    paragraphs = "".join(f"<p>{html.escape(n)}</p>" for n in notes)
    page = (
        f'<!DOCTYPE html>\n<html><head><meta charset="utf-8"><title>{html.escape(title)}</title>'
        f"<style>{_STYLE}</style></head><body><h1>{html.escape(title)}</h1>{paragraphs}"
        f'<div class="grid">{"".join(cards)}</div></body></html>\n'
    )
    path = out / "index.html"
    atomic_write_text(path, page)
    return path
