"""`tmnet generate --geometry-only`: sample shapes from a trained run's SP-VAE and PartVAEs.

For each sample k (deterministic per (seed, k), so a second process with the
same seed reproduces it) OUT/shape_<seed>_<k>/ holds

    shape.obj               the assembled structured mesh (the registered boxes, untextured)
    parts/<part>.obj        every present part's box (template vertex order)
    structure.json          per part: exists, center, symmetric, plane, supports / supported-by names
    preview.png             a part-colored render (view 1 of the 12 evaluation views)

and OUT/contact_sheet.png tiles the previews, OUT/summary.json holds the
checks of `sample_checks` (and `novelty` when a data set is given). Shape
folders are written atomically (an existing one is replaced).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.fileio import atomic_folder, atomic_write_json
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.mesh_io import Mesh, save_mesh
from tmnet_jax.geometry.render import contact_sheet, render, save_png, unit_cube_normalization, view_cameras
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.pipeline.labels import LABEL_COLORS, caption
from tmnet_jax.progress import Progress
from tmnet_jax.sampling.geometry import GeneratedGeometry, GeometryModel

PREVIEW_VIEW = 1


def structure_record(sample: GeneratedGeometry, part_names: tuple[str, ...]) -> dict[str, Any]:
    """The decoded structure code as named JSON fields (present parts only)."""
    layout = StructureLayout(len(part_names))
    out = {}
    for i in np.flatnonzero(sample.exists):
        code = sample.structure[i]
        out[part_names[i]] = {
            "center": code[layout.center].tolist(),
            "supports": [part_names[j] for j in np.flatnonzero(code[layout.supports] > 0.5)],
            "supported_by": [part_names[j] for j in np.flatnonzero(code[layout.supported_by] > 0.5)],
            "symmetric": bool(code[layout.symmetric] > 0.5),
            "plane": code[layout.plane].tolist(),
        }
    return {"parts": out, "mirror_pairs": [[part_names[p.source], part_names[p.target]] for p in sample.shape.pairs]}


def part_meshes(sample: GeneratedGeometry, part_names: tuple[str, ...]) -> dict[str, TexturedMesh]:
    """Every present part as a flat mesh in its label color."""
    faces = sample.shape.box.faces
    return {part_names[i]: TexturedMesh.plain(Mesh(sample.shape.vertices[i], faces, part_names[i]),
                                              LABEL_COLORS.get(part_names[i], (0.6, 0.6, 0.6, 1)))
            for i in np.flatnonzero(sample.exists)}


def preview(sample: GeneratedGeometry, part_names: tuple[str, ...], size: int = 192, caption: str = "") -> np.ndarray:
    """(size, size, 3) uint8 part-colored render of an assembled sample."""
    meshes = list(part_meshes(sample, part_names).values())
    norm = unit_cube_normalization(np.concatenate([m.vertices for m in meshes]))
    image = render(meshes, view_cameras(12)[PREVIEW_VIEW], size, normalization=norm)
    return caption(image, caption) if caption else image


def write_sample(folder: Path, sample: GeneratedGeometry, part_names: tuple[str, ...], size: int = 192) -> np.ndarray:
    """Write one sample's folder atomically (see the module docstring); returns its preview."""
    with atomic_folder(folder) as tmp:
        vertices, faces = sample.shape.merged()
        save_mesh(tmp / "shape.obj", vertices, faces)
        (tmp / "parts").mkdir()
        for i in np.flatnonzero(sample.exists):
            save_mesh(tmp / "parts" / f"{part_names[i]}.obj", sample.shape.vertices[i], sample.shape.box.faces)
        atomic_write_json(tmp / "structure.json", structure_record(sample, part_names))
        image = preview(sample, part_names, size)
        save_png(tmp / "preview.png", image)
    return image


def sample_name(seed: int, k: int) -> str:
    return f"shape_{seed}_{k:04d}"


def generate_geometry(workdir: str | Path, num: int, out: str | Path, *, seed: int = 0, temperature: float = 1.0,
                      mirror: bool = True, floor: bool = True, dataset=None, sheet: int = 16,
                      progress: bool = True) -> dict[str, Any]:
    """Sample `num` shapes and write them under `out` (see the module docstring); returns the summary."""
    from tmnet_jax.pipeline.geometry_eval import novelty, sample_checks

    model = GeometryModel.load(workdir)
    parts = get_category(model.config.category).parts
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    z = model.sample_latents(num, seed=seed, temperature=temperature)
    samples, tiles = [], []
    bar = Progress(num, label="generate", enabled=progress)
    for k in range(num):
        sample = model.decode(z[k : k + 1], mirror=mirror, floor=floor)[0]
        samples.append(sample)
        image = write_sample(out / sample_name(seed, k), sample, parts)
        if k < sheet:
            tiles.append(caption(image, sample_name(seed, k)))
        bar.update(1)
    bar.close()
    if tiles:
        save_png(out / "contact_sheet.png", contact_sheet(tiles, columns=min(4, len(tiles))))
    summary = {"workdir": str(workdir), "num": num, "seed": seed, "temperature": temperature, "mirror": mirror,
               "floor": floor, "shapes": [sample_name(seed, k) for k in range(num)], "checks": sample_checks(samples, parts)}
    if dataset is not None:
        summary["novelty"] = novelty(samples, dataset, progress=progress)
    atomic_write_json(out / "summary.json", summary)
    return summary

