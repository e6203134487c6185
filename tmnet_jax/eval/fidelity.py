"""Representation fidelity: how well the textured box representation stands for a shape.

For each shape: register a box to every part, bake its RGBA atlas, render input
and boxes from the same 12 viewpoints under the same lighting (the input's
unit-cube normalisation for both) and compare by SSIM, over the whole image (the
paper's protocol) and over the shape's pixels only (the foreground of either render:
a long, thin shape such as a plane covers a small part of the frame, and the white
background shared by both renders lifts the whole-image number towards 1); also report
seam consistency of the atlases and the registration Chamfer distance.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from tmnet_jax.data.shapes import load_textured_shape, shapes_in
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import atomic_write_json
from tmnet_jax.geometry.baking import BakeConfig, bake_patches
from tmnet_jax.geometry.box import TemplateBox, patches_to_atlas, seam_consistency, template_box
from tmnet_jax.geometry.cameras import foreground_mask
from tmnet_jax.geometry.export import box_part_mesh, export_glb, export_obj
from tmnet_jax.geometry.image_metrics import masked_ssim
from tmnet_jax.geometry.metrics import chamfer_distance, render_ssim
from tmnet_jax.geometry.parts import SplitConfig
from tmnet_jax.geometry.png import save_png
from tmnet_jax.geometry.registration import RegistrationConfig, register_to_mesh
from tmnet_jax.geometry.render import contact_sheet, render_views, unit_cube_normalization
from tmnet_jax.geometry.textured import TexturedMesh, concatenate
from tmnet_jax.progress import Progress


@dataclass(frozen=True)
class RepresentationConfig:
    """Settings of a representation run.

    category: whose template box (grid) to use. views, size: renders compared
    (12 views at 256 x 256 is the paper's protocol).
    """

    category: str = "chair"
    registration: RegistrationConfig = field(default_factory=RegistrationConfig)
    bake: BakeConfig = field(default_factory=BakeConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    views: int = 12
    size: int = 256


@dataclass
class BoxedPart:
    """A part as a textured box: vertices (N, 3), patches (6, l, l, 4) uint8, fit and timings."""

    name: str
    vertices: np.ndarray
    patches: np.ndarray
    chamfer: float
    seconds: dict[str, float]

    @property
    def atlas(self) -> np.ndarray:
        return patches_to_atlas(self.patches, fill=0)

    @property
    def seam(self) -> float:
        """Seam consistency: mean |RGBA difference| in [0, 1] over the 12 seam border pairs."""
        return seam_consistency(self.patches.astype(np.float64) / 255.0)


def bake_parts(
    registered: Mapping[str, np.ndarray],
    parts: Mapping[str, TexturedMesh],
    box: TemplateBox,
    bake: BakeConfig = BakeConfig(),
) -> dict[str, np.ndarray]:
    """RGBA patches (6, l, l, 4) uint8 per part, from registered box vertices {name: (N, 3)}."""
    whole = concatenate(list(parts.values()))
    return {name: bake_patches(registered[name], box, parts[name], whole, bake) for name in registered}


def box_textured_parts(
    parts: Mapping[str, TexturedMesh],
    box: TemplateBox,
    registration: RegistrationConfig = RegistrationConfig(),
    bake: BakeConfig = BakeConfig(),
    progress: Callable[[str], None] | None = None,
) -> dict[str, BoxedPart]:
    """Register and bake every part of a textured shape."""
    whole = concatenate(list(parts.values()))
    out = {}
    for name, part in parts.items():
        t0 = time.perf_counter()
        vertices = register_to_mesh(part.mesh, box, registration).vertices
        t1 = time.perf_counter()
        patches = bake_patches(vertices, box, part, whole, bake)
        t2 = time.perf_counter()
        diag = float(np.linalg.norm(part.vertices.max(0) - part.vertices.min(0)))
        chamfer = (
            chamfer_distance(vertices, box.faces, part.vertices, part.faces, samples=4000).relative(diag).symmetric
        )
        out[name] = BoxedPart(name, vertices, patches, chamfer, {"registration": t1 - t0, "bake": t2 - t1})
        if progress is not None:
            progress(name)
    return out


def box_meshes(boxed: Mapping[str, BoxedPart], box: TemplateBox) -> dict[str, TexturedMesh]:
    """The textured box meshes of boxed parts (for rendering and export)."""
    return {name: box_part_mesh(p.vertices, p.atlas, box, name) for name, p in boxed.items()}


def write_textured_boxes(meshes: Mapping[str, TexturedMesh], folder: Path, renders_in=None, renders_box=None) -> None:
    """FOLDER/boxes.glb, boxes.obj (+ MTL, PNGs) and, when given, input.png / boxes.png contact sheets."""
    export_glb(meshes, folder / "boxes.glb")
    export_obj(meshes, folder, "boxes")
    if renders_in is not None:
        save_png(folder / "input.png", contact_sheet(renders_in, columns=6))
    if renders_box is not None:
        save_png(folder / "boxes.png", contact_sheet(renders_box, columns=6))


def compare_renders(original: list[TexturedMesh], boxes: list[TexturedMesh], views: int, size: int):
    """Per-view SSIM of two renderings under one normalisation (the original's); returns (ssims, renders_a,
    renders_b)."""
    norm = unit_cube_normalization(np.concatenate([m.vertices for m in original]))
    renders_a = render_views(original, views=views, size=size, normalization=norm)
    renders_b = render_views(boxes, views=views, size=size, normalization=norm)
    return [render_ssim(a, b) for a, b in zip(renders_a, renders_b)], renders_a, renders_b


def foreground_ssim(a: np.ndarray, b: np.ndarray) -> float:
    """SSIM of two (H, W, 3) uint8 renders on the same plain background over the pixels either shows the shape
    on (its 7 x 7 windows still see the background at the silhouette)."""
    return masked_ssim(a, b, foreground_mask(a) | foreground_mask(b))


def evaluate_shape(
    path: Path, config: RepresentationConfig, out_dir: Path | None = None, progress: bool = False
) -> dict:
    """Fidelity numbers of one shape; with `out_dir`, also its box GLB / OBJ and contact sheets."""
    start = time.perf_counter()
    parts = load_textured_shape(path, config.split)
    box = template_box(config.category, l=config.bake.l)
    bar = Progress(len(parts), f"{path.name[:24]:>24}", enabled=progress, min_interval=0.0)
    boxed = box_textured_parts(parts, box, config.registration, config.bake, progress=lambda p: bar.update(part=p))
    bar.close()
    meshes = box_meshes(boxed, box)
    ssims, renders_in, renders_box = compare_renders(
        list(parts.values()), list(meshes.values()), config.views, config.size
    )
    foreground = [foreground_ssim(a, b) for a, b in zip(renders_in, renders_box)]
    result = {
        "name": path.name if path.is_dir() else path.stem,
        "path": str(path),
        "ssim": float(np.mean(ssims)),
        "foreground_ssim": float(np.mean(foreground)),
        "seam": float(np.mean([p.seam for p in boxed.values()])),
        "chamfer": float(np.mean([p.chamfer for p in boxed.values()])),
        "num_parts": len(parts),
        "view_ssim": [round(float(s), 5) for s in ssims],
        "seconds": round(time.perf_counter() - start, 2),
    }
    if out_dir is not None:
        write_textured_boxes(meshes, out_dir / result["name"], renders_in, renders_box)
    return result


def evaluate_representation(
    path: str | Path,
    config: RepresentationConfig = RepresentationConfig(),
    json_out: str | Path | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> dict:
    """Fidelity of every shape a path names (a shape, or a folder of shapes); bad shapes are skipped and listed.

    Returns (and writes to `json_out`) {"mean_ssim", "mean_seam", "mean_chamfer", "shapes": [...], "failed": [...]}.
    """
    shapes = shapes_in(path)
    out_dir = Path(out_dir) if out_dir is not None else None
    done, failed = [], []
    with Progress(len(shapes), "shapes", enabled=progress and len(shapes) > 1, min_interval=0.0) as bar:
        for shape in shapes:
            try:
                done.append(evaluate_shape(shape, config, out_dir, progress=progress))
            except TmnetError as exc:
                failed.append({"name": shape.name, "path": str(shape), "reason": str(exc)})
            bar.update(shape=shape.name)
            if json_out is not None:  # written after every shape: a killed run keeps what it measured
                atomic_write_json(json_out, _report(done, failed, config))
    report = _report(done, failed, config)
    if json_out is not None:
        atomic_write_json(json_out, report)
    return report


def _report(done: list[dict], failed: list[dict], config: RepresentationConfig) -> dict:
    mean = lambda key: float(np.mean([d[key] for d in done])) if done else float("nan")  # noqa: E731
    return {
        "mean_ssim": mean("ssim"),
        "mean_foreground_ssim": mean("foreground_ssim"),
        "mean_seam": mean("seam"),
        "mean_chamfer": mean("chamfer"),
        "num_shapes": len(done),
        "views": config.views,
        "size": config.size,
        "l": config.bake.l,
        "shapes": done,
        "failed": failed,
        "units": (
            "ssim, foreground_ssim in [-1, 1]; seam: mean |RGBA difference| in [0, 1]; chamfer relative to each "
            "part's diagonal"
        ),
    }
