"""Interpolation between two prepared shapes: geometry in the SP-VAE latent space, textures in the
TextureVAE's continuous z_e maps."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.box import atlas_to_patches, texels_to_unit
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.inference.shapes import TexturedShape, step_name, structure_record
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.sampling.textures import textured_parts

if TYPE_CHECKING:
    from tmnet_jax.inference.run import Run


@partial(jax.jit, static_argnums=0)
def _z_e(graphdef, params, extra, patches):
    """One part's patches (6, l, l, C) -> its z_e maps per level (H, W, D)."""
    return tuple(z[0] for z in model_of(graphdef, params, extra).encode_parts(patches[None]).z_e)


@partial(jax.jit, static_argnums=0)
def _decode_z_e(graphdef, params, extra, z_e):
    """z_e maps per level (H, W, D) -> one part's patches (6, l, l, C), each map quantised to its nearest codes."""
    patches = model_of(graphdef, params, extra).decode_parts(tuple(z[None] for z in z_e), quantise=True)
    return jnp.clip(patches[0], -1.0, 1.0)


def read_prepared_shape(folder: str | Path, category: str, l: int, run: str | Path) -> dict[str, Any]:
    """A prepared shape folder DATASET/shapes/<name> of `category` at atlas size l (those of `run`, named in the
    error otherwise) -> {"name", "exists" (n,) bool, "features" (n, N, 9) raw, "structure", "patches": {part
    index: (6, l, l, C) float32 in [-1, 1]}}, read through its Dataset."""
    dataset, name = Dataset.open_shape(folder)
    if dataset.category != category:
        raise TmnetError(f"{folder}: a {dataset.category} shape, but {run} is a {category} run")
    if dataset.l != l:
        raise TmnetError(
            f"{folder}: prepared at l = {dataset.l}, but {run} was trained at l = {l}; prepare the shapes again "
            f"with `tmnet data prepare ... --l {l}`"
        )
    parts = get_category(category).parts
    g = dataset.geometry(name)
    exists = g["exists"].astype(bool)
    patches = {int(i): texels_to_unit(atlas_to_patches(dataset.atlas(name, parts[i]))) for i in np.flatnonzero(exists)}
    return {"name": name, "exists": exists, "features": g["features"], "structure": g["structure"], "patches": patches}


class Interpolation:
    """Two shapes encoded for interpolation. Geometry is blended in the SP-VAE latent space (posterior means
    of the shapes' PartVAE latents and structure); each part's texture in the TextureVAE's continuous z_e
    maps, quantised to the nearest codes and decoded. A part only one shape has keeps that shape's texture;
    a decoded part neither has takes the blended texture of the first part."""

    def __init__(self, run: Run, ends: list[dict[str, Any]]):
        self.run, self.ends = run, ends
        vaes, self._textures = run.geometry.part_vaes, run.texture_vaes
        self.z = []
        for shape in ends:
            latents = vaes.encode(vaes.normalizer.normalize(shape["features"]).astype(np.float32), shape["exists"])
            self.z.append(run.geometry.encode(latents[None], shape["structure"][None].astype(np.float32))[0])
        self.maps = [{p: _z_e(*self._graph(p), jnp.asarray(x)) for p, x in shape["patches"].items()} for shape in ends]

    def _graph(self, part: int):
        assert self._textures is not None  # Run.interpolation checks that the run has its TextureVAEs
        return split_model(self._textures.of(part))

    @property
    def latent_distance(self) -> float:
        """Euclidean distance of the two shapes' SP-VAE latents."""
        return float(np.linalg.norm(self.z[1] - self.z[0]))

    def at(self, k: int, t: float) -> TexturedShape:
        """The blend at t in [0, 1] as result step_<k>."""
        sample = self.run.geometry.decode(((1 - t) * self.z[0] + t * self.z[1])[None])[0]
        maps, textures = self.maps, {}
        for index in np.flatnonzero(sample.exists):
            p = src = int(index)
            if p in maps[0] and p in maps[1]:
                have = (maps[0][p], maps[1][p])
            elif p in maps[0] or p in maps[1]:
                one = (maps[0] if p in maps[0] else maps[1])[p]
                have = (one, one)
            else:
                src = 0  # neither shape has it: the blended first part's texture, through that part's model
                have = (maps[0][src], maps[1][src])
            blend = tuple((1 - t) * a + t * b for a, b in zip(*have))
            textures[p] = {"patches": np.asarray(_decode_z_e(*self._graph(src), blend))}
        assert self.run.l is not None  # set with the run's TextureVAEs
        parts = textured_parts(sample.shape.vertices, textures, self.run.category.name, self.run.l)
        return TexturedShape(step_name(k), parts, structure_record(sample, self.run.part_names), textures, sample)
