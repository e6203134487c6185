"""`tmnet interpolate`: a sequence of textured shapes between two prepared shapes, as in the paper.

Geometry is interpolated in the SP-VAE latent space: each shape's parts are
encoded by their PartVAEs, the shape by the SP-VAE (posterior means), the
latent is blended linearly and decoded (structure, parts, assembly). Textures
are interpolated in the TextureVAE's continuous z_e maps: each part's six
patches are encoded, the top and bottom z_e maps of the two shapes are blended
with the same weight, quantised to their nearest codes and decoded. A part
only one of the two shapes has keeps that shape's texture; a decoded part
neither has takes the blended seed-part texture.

Inputs are prepared shape folders (DATASET/shapes/<name>: geometry.npz and
atlas_<part>.png). OUT/step_<k>/ holds each step (as in `tmnet generate`),
OUT/strip.png the previews side by side, OUT/index.html the gallery.
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tmnet_jax.data.dataset import DatasetError, read_png_rgba
from tmnet_jax.errors import ShapeError
from tmnet_jax.fileio import atomic_write_json, read_npz
from tmnet_jax.geometry.box import atlas_to_patches
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.render import contact_sheet, save_png
from tmnet_jax.pipeline.gallery import write_gallery
from tmnet_jax.pipeline.generate import gallery_item, structure_record, textured_parts, write_textured
from tmnet_jax.progress import Progress
from tmnet_jax.sampling.geometry import GeometryModel
from tmnet_jax.train.state import model_of, split_model
from tmnet_jax.train.texture_vae import load_texture_vae


def read_prepared_shape(folder: str | Path, parts: tuple[str, ...]) -> dict[str, Any]:
    """A prepared shape folder -> {"name", "exists" (n,) bool, "features" (n, N, 9) raw, "structure",
    "patches": {part index: (6, l, l, 4) float32 in [-1, 1]}}; DatasetError naming the folder when incomplete."""
    folder = Path(folder)
    path = folder / "geometry.npz"
    if not path.exists():
        raise DatasetError(f"{folder}: not a prepared shape folder (no geometry.npz; use DATASET/shapes/<name>)")
    g = read_npz(path)
    exists = g["exists"].astype(bool)
    patches = {}
    for i in np.flatnonzero(exists):
        atlas = read_png_rgba(folder / f"atlas_{parts[i]}.png")
        patches[int(i)] = atlas_to_patches(atlas).astype(np.float32) / 127.5 - 1.0
    return {"name": folder.name, "exists": exists, "features": g["features"], "structure": g["structure"], "patches": patches}


@partial(jax.jit, static_argnums=0)
def _z_e(graphdef, params, extra, patches):
    encoded = model_of(graphdef, params, extra).encode(patches)
    return encoded.z_e_top, encoded.z_e_bottom


@partial(jax.jit, static_argnums=0)
def _decode_z_e(graphdef, params, extra, z_top, z_bottom):
    model = model_of(graphdef, params, extra)
    q_top = model.quant_t(z_top)[0]
    q_bottom = model.quant_b(z_bottom)[0]
    return jnp.clip(model.decode(q_top, q_bottom), -1.0, 1.0)


def interpolate_shapes(workdir: str | Path, a: str | Path, b: str | Path, steps: int, out: str | Path, *,
                       views: int = 12, size: int = 256, progress: bool = True) -> dict[str, Any]:
    """Write `steps` shapes from a (t = 0) to b (t = 1) into `out` (see the module docstring); returns the summary."""
    if steps < 2:
        raise ShapeError(f"--steps must be at least 2 (the two ends), got {steps}")
    geometry = GeometryModel.load(workdir)
    texture_vae, tex_config, _ = load_texture_vae(workdir)
    category = get_category(geometry.config.category)
    ends = [read_prepared_shape(p, category.parts) for p in (a, b)]
    vaes = geometry.part_vaes
    z = []
    for shape in ends:
        features = vaes.normalizer.normalize(shape["features"]).astype(np.float32)
        latents = vaes.encode(features, shape["exists"])
        z.append(geometry.encode(latents[None], shape["structure"][None].astype(np.float32))[0])
    graph = split_model(texture_vae)
    maps = [{p: _z_e(*graph, jnp.asarray(x)) for p, x in shape["patches"].items()} for shape in ends]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    previews, items, names = [], [], []
    bar = Progress(steps, label="interpolate", enabled=progress)
    for k, t in enumerate(np.linspace(0.0, 1.0, steps)):
        sample = geometry.decode(((1 - t) * z[0] + t * z[1])[None])[0]
        textures = {}
        for p in np.flatnonzero(sample.exists):
            p = int(p)
            if p in maps[0] and p in maps[1]:
                have = (maps[0][p], maps[1][p])
            elif p in maps[0] or p in maps[1]:
                have = (maps[0] if p in maps[0] else maps[1])[p], (maps[0] if p in maps[0] else maps[1])[p]
            else:
                have = (maps[0][0], maps[1][0])  # neither shape has it: the blended seed texture
            z_top = (1 - t) * have[0][0] + t * have[1][0]
            z_bottom = (1 - t) * have[0][1] + t * have[1][1]
            textures[p] = {"patches": np.asarray(_decode_z_e(*graph, z_top, z_bottom))}
        meshes = textured_parts(sample.shape.vertices, textures, category.name, tex_config.l)
        name = f"step_{k:02d}"
        images = write_textured(out / name, meshes, {"structure.json": structure_record(sample, category.parts)}, views, size)
        previews.append(images[min(1, len(images) - 1)])
        names.append(name)
        items.append(gallery_item(name, f"t = {t:.2f}"))
        bar.update(1)
    bar.close()
    save_png(out / "strip.png", contact_sheet(previews, columns=len(previews)))
    write_gallery(out, f"tmnet interpolate: {ends[0]['name']} -> {ends[1]['name']} ({steps} steps)", items)
    summary = {"workdir": str(workdir), "a": str(a), "b": str(b), "steps": steps, "results": names,
               "latent_distance": float(np.linalg.norm(z[1] - z[0]))}
    atomic_write_json(out / "summary.json", summary)
    return summary
