"""`tmnet generate`: sample textured shapes (or, with --geometry-only, untextured ones) from a trained run.

Textured (`generate`): for each sample k (deterministic per (seed, k))
OUT/shape_<seed>_<k>/ holds

    shape.glb                    the textured boxes (one material per part, alphaMode MASK)
    shape.obj, shape.mtl, *.png  the same as OBJ + MTL + RGBA atlases
    structure.json               the decoded structure (as below); "transparent": each part's fraction
                                 of transparent texels (its holes); "texture_from": the mirror partners
                                 that took their pair's texture
    renders/view_NN.png          the 12 evaluation views; views.png: them as one sheet
    preview.png                  view 1

and OUT/index.html is a static gallery page of every result, OUT/summary.json
the settings, the geometry checks, per part how many shapes have holes
("holes") and timings.

Geometry only (`generate --geometry-only`): for each sample k (deterministic per (seed, k), so a second process with the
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

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tmnet_jax.fileio import atomic_folder, atomic_write_json
from tmnet_jax.geometry.assembly import MirrorPair
from tmnet_jax.geometry.box import patches_to_atlas, template_box, transparent_fraction
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.export import box_part_mesh, export_glb, export_obj
from tmnet_jax.geometry.mesh_io import Mesh, save_mesh
from tmnet_jax.geometry.render import contact_sheet, render, render_views, save_png, unit_cube_normalization, view_cameras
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



def textured_parts(vertices: np.ndarray, textures: dict[int, dict], category: str, l: int) -> dict[str, TexturedMesh]:
    """Every textured part (part index -> {"patches"}) as its box, vertices (n, N, 3), with the sampled
    RGBA atlas (l x l patches, alpha thresholded)."""
    from tmnet_jax.sampling.textures import patches_to_uint8

    box, part_names = template_box(category, l), get_category(category).parts
    return {part_names[p]: box_part_mesh(vertices[p], patches_to_atlas(patches_to_uint8(t["patches"])), box, part_names[p])
            for p, t in sorted(textures.items())}


def mirror_shared(pairs: Sequence[MirrorPair], exists: np.ndarray) -> dict[int, int]:
    """Target part -> source part of every mirror pair whose two parts exist (exists (n,) bool)."""
    return {p.target: p.source for p in pairs if exists[p.target] and exists[p.source]}


def transparent_fractions(textures: dict[int, dict], category: str) -> dict[str, float]:
    """Per textured part (part index -> {"patches"}): the fraction of its six patches' texels that are
    transparent (decoded alpha <= 0), i.e. how much of the part shows holes."""
    from tmnet_jax.sampling.textures import patches_to_uint8

    names = get_category(category).parts
    return {names[p]: round(transparent_fraction(patches_to_uint8(t["patches"])), 5) for p, t in sorted(textures.items())}


def holes_summary(fractions: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """Over results' transparent_fractions: per part, how many results have any hole and the largest fraction."""
    parts = sorted({p for f in fractions for p in f})
    return {p: {"with_holes": sum(f.get(p, 0.0) > 0 for f in fractions), "of": sum(p in f for f in fractions),
                "max_fraction": max(f.get(p, 0.0) for f in fractions)} for p in parts}


def write_textured(folder: Path, parts: dict[str, TexturedMesh], extra_json: dict[str, Any], views: int = 12,
                   size: int = 256) -> list[np.ndarray]:
    """One textured result's folder, written atomically (see the module docstring); returns the renders."""
    with atomic_folder(folder) as tmp:
        export_glb(parts, tmp / "shape.glb")
        export_obj(parts, tmp, stem="shape")
        for name, data in extra_json.items():
            atomic_write_json(tmp / name, data)
        images = render_views(list(parts.values()), views=views, size=size)
        (tmp / "renders").mkdir()
        for k, image in enumerate(images):
            save_png(tmp / "renders" / f"view_{k:02d}.png", image)
        save_png(tmp / "views.png", contact_sheet(images, columns=min(6, len(images))))
        save_png(tmp / "preview.png", images[min(PREVIEW_VIEW, len(images) - 1)])
    return images


def gallery_item(name: str, caption: str = "") -> dict:
    """The gallery card of a result folder OUT/<name>/."""
    return {"name": name, "image": f"{name}/preview.png", "caption": caption,
            "links": {"12 views": f"{name}/views.png", "GLB": f"{name}/shape.glb", "OBJ": f"{name}/shape.obj"}}


def generate(workdir: str | Path, num: int, out: str | Path, *, seed: int = 0, temperature: float = 1.0,
             vgg16: str | Path | None = None, views: int = 12, size: int = 256, share_mirrored: bool = True,
             progress: bool = True) -> dict[str, Any]:
    """Sample `num` textured shapes from scratch into `out` (see the module docstring); returns the summary.

    Per shape: SP-VAE sample -> geometry -> seed part's top and bottom priors -> TextureVAE decoder ->
    seed texture features -> the other parts' priors -> decoded atlases. Shape k uses the SP-VAE draw
    of (seed, k) and the texture key fold_in(key(seed), k). With share_mirrored, the second part of
    each mirror pair (left / right legs, arms) takes its partner's texture instead of its own draw
    (the paper samples every part on its own: share_mirrored=False).
    """
    import jax

    from tmnet_jax.pipeline.gallery import write_gallery
    from tmnet_jax.pipeline.geometry_eval import sample_checks
    from tmnet_jax.sampling.textures import TextureModel, geometry_vectors

    geometry_model = GeometryModel.load(workdir)
    textures = TextureModel.load(workdir, vgg16=vgg16)
    parts = get_category(geometry_model.config.category).parts
    kind = textures.config.prior_geometry
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    z = geometry_model.sample_latents(num, seed=seed, temperature=temperature)
    key = jax.random.key(seed)
    samples, items, seconds, transparent = [], [], [], []
    bar = Progress(num, label="generate", enabled=progress)
    for k in range(num):
        t0 = time.perf_counter()
        sample = geometry_model.decode(z[k : k + 1])[0]
        vectors = geometry_vectors(kind, sample.exists, sample.part_latents, sample.features, sample.structure)
        shared = mirror_shared(sample.shape.pairs, sample.shape.exists) if share_mirrored else {}
        drawn = textures.sample_shape(vectors, jax.random.fold_in(key, k), temperature, shared)
        meshes = textured_parts(sample.shape.vertices, drawn, geometry_model.config.category, textures.config.l)
        name = sample_name(seed, k)
        transparent.append(transparent_fractions(drawn, geometry_model.config.category))
        record = structure_record(sample, parts) | {"transparent": transparent[-1],
                                                    "texture_from": {parts[t]: parts[s] for t, s in shared.items()}}
        write_textured(out / name, meshes, {"structure.json": record}, views, size)
        samples.append(sample)
        seconds.append(time.perf_counter() - t0)
        items.append(gallery_item(name, f"{int(sample.exists.sum())} parts"))
        bar.update(1)
    bar.close()
    write_gallery(out, f"tmnet generate: {num} shapes from {workdir} (seed {seed}, temperature {temperature})", items)
    summary = {"workdir": str(workdir), "num": num, "seed": seed, "temperature": temperature,
               "shapes": [sample_name(seed, k) for k in range(num)], "checks": sample_checks(samples, parts),
               "holes": holes_summary(transparent), "seconds_per_shape": seconds}
    atomic_write_json(out / "summary.json", summary)
    return summary
