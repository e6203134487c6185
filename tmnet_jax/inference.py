"""The inference API: a trained run loaded for generation, texturing and interpolation.

    from tmnet_jax.inference import load_run
    from tmnet_jax.pipeline.results import write_textured

    run = load_run("demo_out/run")
    shapes = run.generate(4, seed=0)                       # [TexturedShape], in memory
    textured = run.texture("demo_out/raw/chair_00021", 2)  # textures for a given untextured shape
    steps = run.interpolate("ds/shapes/a", "ds/shapes/b", 5)
    write_textured("out/" + shapes[0].name, shapes[0])     # GLB, OBJ + MTL + PNGs, renders

Loading reads only the run folder (model parameters, normaliser, statistics,
the encoded maps' index), never the data set, and imports no training code
(neither `tmnet_jax.train` nor optax): a machine that only generates needs the
checkpoints alone. Every result is a function of (run, seed, index, settings),
so a second process reproduces it exactly.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.raw import load_raw_shape
from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.geometry.assembly import mirror_sources, symmetric_pairs
from tmnet_jax.geometry.box import atlas_to_patches, texels_to_unit
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.shape import build_box_shape
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.models.pure import model_of, split_model
from tmnet_jax.models.texture_vae import TextureVAE
from tmnet_jax.runs.encoded import INDEX
from tmnet_jax.runs.layout import PRIOR_ORDER, TEXTURE_VAE, RunLayout, prior_stage
from tmnet_jax.runs.restore import load_texture_vae
from tmnet_jax.sampling.geometry import GeneratedGeometry, GeometryModel
from tmnet_jax.sampling.textures import TextureModel, geometry_vectors, textured_parts, transparent_fractions


@dataclass(frozen=True, eq=False)
class TexturedShape:
    """One textured result, in memory.

    name: its result folder name (shape_<seed>_<k>, <shape>_<k>, step_<k>); parts: part name -> the
    part's box as a TexturedMesh with its RGBA atlas; record: what structure.json holds (structure,
    "transparent" per part, "texture_from" for mirror partners); textures: part index -> {"patches"
    (6, l, l, C) in [-1, 1] (and "top", "bottom" index maps when sampled)}; geometry: the decoded
    shape when it came from the SP-VAE (None for a given shape's own boxes).
    """

    name: str
    parts: dict[str, TexturedMesh]
    record: dict[str, Any]
    textures: dict[int, dict] = field(repr=False)
    geometry: GeneratedGeometry | None = field(default=None, repr=False)


@dataclass(frozen=True, eq=False)
class BoxedInput:
    """A given untextured shape in the box representation, ready for texturing.

    name: the shape's name; exists (n,) bool; vertices (n, N, 3) registered boxes; features (n, N, 9)
    normalised ACAP features; structure (n, 2n+9); latents (n, d) PartVAE posterior means;
    registration_seconds: the time the box representation took.
    """

    name: str
    exists: np.ndarray
    vertices: np.ndarray
    features: np.ndarray
    structure: np.ndarray
    latents: np.ndarray
    registration_seconds: float


def structure_record(sample: GeneratedGeometry, part_names: tuple[str, ...]) -> dict[str, Any]:
    """The decoded structure code as named JSON fields (present parts only) and the mirror pairs."""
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


@partial(jax.jit, static_argnums=0)
def _z_e(graphdef, params, extra, patches):
    encoded = model_of(graphdef, params, extra).encode(patches)
    return encoded.z_e_top, encoded.z_e_bottom


@partial(jax.jit, static_argnums=0)
def _decode_z_e(graphdef, params, extra, z_top, z_bottom):
    return jnp.clip(model_of(graphdef, params, extra).decode_z_e(z_top, z_bottom), -1.0, 1.0)


class Run:
    """A trained run's models (see `load_run`). geometry: the PartVAEs and the SP-VAE; textures: the
    TextureVAE and the four priors (None when the run has no trained priors); texture_vae: the
    TextureVAE (also without priors, for interpolation)."""

    def __init__(
        self,
        workdir: str | Path,
        geometry: GeometryModel,
        textures: TextureModel | None = None,
        texture_vae: TextureVAE | None = None,
        l: int | None = None,
    ):
        self.workdir, self.geometry, self.textures = Path(workdir), geometry, textures
        self.texture_vae = textures.texture_vae if textures is not None else texture_vae
        self.l = textures.config.l if textures is not None else l  # atlas patch size in texels
        self.category = get_category(geometry.config.category)

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(self.category.parts)

    def _need_textures(self) -> TextureModel:
        if self.textures is None:
            missing = [
                s
                for s in (TEXTURE_VAE, *(prior_stage(*p) for p in PRIOR_ORDER))
                if not RunLayout(self.workdir).has_stage(s)
            ]
            raise TmnetError(f"{self.workdir}: no trained texture stages ({', '.join(missing)}); run `tmnet train all`")
        return self.textures

    def _textured(
        self,
        name: str,
        vertices: np.ndarray,
        drawn: dict[int, dict],
        record: dict[str, Any],
        shared: dict[int, int],
        geometry: GeneratedGeometry | None = None,
    ) -> TexturedShape:
        parts = textured_parts(vertices, drawn, self.category.name, self.l)
        names = self.part_names
        record = record | {
            "transparent": transparent_fractions(drawn, self.category.name),
            "texture_from": {names[t]: names[s] for t, s in shared.items()},
        }
        return TexturedShape(name, parts, record, drawn, geometry)

    # -- generation -------------------------------------------------------------------------------
    def generate_geometry(
        self,
        num: int,
        seed: int = 0,
        temperature: float = 1.0,
        *,
        mirror: bool = True,
        floor: bool = True,
        start: int = 0,
    ) -> list[GeneratedGeometry]:
        """Untextured shapes start .. start + num - 1 of `seed` (shape k depends only on (seed, k))."""
        z = self.geometry.sample_latents(num, seed=seed, temperature=temperature, start=start)
        return [self.geometry.decode(z[k : k + 1], mirror=mirror, floor=floor)[0] for k in range(num)]

    def generate_one(
        self, k: int, seed: int = 0, temperature: float = 1.0, share_mirrored: bool = True
    ) -> TexturedShape:
        """Textured shape k of `seed`: SP-VAE draw (seed, k) -> geometry -> seed part's priors -> TextureVAE
        decoder -> seed texture features -> the other parts' priors, with texture key fold_in(key(seed), k).
        share_mirrored: the second part of each mirror pair takes its partner's texture (the paper samples
        every part on its own: False)."""
        textures = self._need_textures()
        from tmnet_jax.pipeline.results import sample_name

        sample = self.geometry.decode(self.geometry.sample_latents(1, seed=seed, temperature=temperature, start=k))[0]
        vectors = geometry_vectors(
            textures.config.prior_geometry, sample.exists, sample.part_latents, sample.features, sample.structure
        )
        shared = mirror_sources(sample.shape.pairs, sample.shape.exists) if share_mirrored else {}
        drawn = textures.sample_shape(vectors, jax.random.fold_in(jax.random.key(seed), k), temperature, shared)
        return self._textured(
            sample_name(seed, k),
            sample.shape.vertices,
            drawn,
            structure_record(sample, self.part_names),
            shared,
            sample,
        )

    def generate(
        self, num: int, seed: int = 0, temperature: float = 1.0, share_mirrored: bool = True
    ) -> list[TexturedShape]:
        """Textured shapes 0 .. num - 1 of `seed` (see `generate_one`)."""
        return [self.generate_one(k, seed, temperature, share_mirrored) for k in range(num)]

    # -- texturing a given shape ------------------------------------------------------------------
    def boxed_input(self, shape_dir: str | Path) -> BoxedInput:
        """A raw shape folder (one mesh per part, named after the category's part list) in the box
        representation: registration, ACAP features, structure codes, PartVAE latents."""
        shape_dir = Path(shape_dir)
        meshes = load_raw_shape(shape_dir, self.category.name)
        if self.category.seed not in meshes:
            raise ShapeError(
                f"{shape_dir}: no {self.category.seed} part; the seed part's texture conditions every other part"
            )
        t0 = time.perf_counter()
        boxed = build_box_shape(meshes, self.category.name, shape_dir.name)
        vaes = self.geometry.part_vaes
        n, box = self.category.num_parts, boxed.box
        exists = np.zeros(n, bool)
        vertices = np.zeros((n, box.num_vertices, 3))
        features = np.zeros((n, box.num_vertices, 9), np.float32)
        for name, part in boxed.parts.items():
            i = self.category.part_index(name)
            exists[i], vertices[i] = True, part.vertices
            features[i] = vaes.normalizer.normalize(part.features)
        seconds = time.perf_counter() - t0
        return BoxedInput(
            shape_dir.name, exists, vertices, features, boxed.structure, vaes.encode(features, exists), seconds
        )

    def texture_one(
        self, shape: BoxedInput, k: int, seed: int = 0, temperature: float = 1.0, share_mirrored: bool = True
    ) -> TexturedShape:
        """Texture k of a given shape (texture key fold_in(key(seed), k)), on the shape's own boxes."""
        textures = self._need_textures()
        vectors = geometry_vectors(
            textures.config.prior_geometry, shape.exists, shape.latents, shape.features, shape.structure
        )
        shared = mirror_sources(symmetric_pairs(shape.structure, shape.exists), shape.exists) if share_mirrored else {}
        drawn = textures.sample_shape(vectors, jax.random.fold_in(jax.random.key(seed), k), temperature, shared)
        layout = StructureLayout(self.category.num_parts)
        structure = {
            self.category.parts[i]: {"center": shape.structure[i, layout.center].tolist()}
            for i in np.flatnonzero(shape.exists)
        }
        return self._textured(f"{shape.name}_{k}", shape.vertices, drawn, {"parts": structure}, shared)

    def texture(
        self, shape_dir: str | Path, num: int, seed: int = 0, temperature: float = 1.0, share_mirrored: bool = True
    ) -> list[TexturedShape]:
        """`num` textures of the shape in a raw shape folder (see `boxed_input`, `texture_one`)."""
        if num < 1:
            raise ShapeError(f"--num must be at least 1, got {num}")
        shape = self.boxed_input(shape_dir)
        return [self.texture_one(shape, k, seed, temperature, share_mirrored) for k in range(num)]

    # -- interpolation ----------------------------------------------------------------------------
    def interpolation(self, a: str | Path, b: str | Path) -> "Interpolation":
        """The two ends of an interpolation: prepared shape folders (DATASET/shapes/<name>)."""
        if self.texture_vae is None:
            raise TmnetError(f"{self.workdir}: no trained TextureVAE; run `tmnet train texture-vae`")
        return Interpolation(self, [read_prepared_shape(p, self.part_names) for p in (a, b)])

    def interpolate(self, a: str | Path, b: str | Path, steps: int) -> list[TexturedShape]:
        """`steps` shapes from a (t = 0) to b (t = 1), both ends included (see `Interpolation`)."""
        if steps < 2:
            raise ShapeError(f"--steps must be at least 2 (the two ends), got {steps}")
        ends = self.interpolation(a, b)
        return [ends.at(k, t) for k, t in enumerate(np.linspace(0.0, 1.0, steps))]


def read_prepared_shape(folder: str | Path, parts: tuple[str, ...]) -> dict[str, Any]:
    """A prepared shape folder DATASET/shapes/<name> -> {"name", "exists" (n,) bool, "features" (n, N, 9) raw,
    "structure", "patches": {part index: (6, l, l, 4) float32 in [-1, 1]}}, read through its Dataset."""
    dataset, name = Dataset.open_shape(folder)
    g = dataset.geometry(name)
    exists = g["exists"].astype(bool)
    patches = {int(i): texels_to_unit(atlas_to_patches(dataset.atlas(name, parts[i]))) for i in np.flatnonzero(exists)}
    return {"name": name, "exists": exists, "features": g["features"], "structure": g["structure"], "patches": patches}


class Interpolation:
    """Two shapes encoded for interpolation. Geometry is blended in the SP-VAE latent space (posterior means
    of the shapes' PartVAE latents and structure); each part's texture in the TextureVAE's continuous z_e
    maps, quantised to the nearest codes and decoded. A part only one shape has keeps that shape's texture;
    a decoded part neither has takes the blended seed-part texture."""

    def __init__(self, run: Run, ends: list[dict[str, Any]]):
        self.run, self.ends = run, ends
        vaes, self._graph = run.geometry.part_vaes, split_model(run.texture_vae)
        self.z = []
        for shape in ends:
            latents = vaes.encode(vaes.normalizer.normalize(shape["features"]).astype(np.float32), shape["exists"])
            self.z.append(run.geometry.encode(latents[None], shape["structure"][None].astype(np.float32))[0])
        self.maps = [{p: _z_e(*self._graph, jnp.asarray(x)) for p, x in shape["patches"].items()} for shape in ends]

    @property
    def latent_distance(self) -> float:
        """Euclidean distance of the two shapes' SP-VAE latents."""
        return float(np.linalg.norm(self.z[1] - self.z[0]))

    def at(self, k: int, t: float) -> TexturedShape:
        """The blend at t in [0, 1] as result step_<k>."""
        from tmnet_jax.pipeline.results import step_name

        sample = self.run.geometry.decode(((1 - t) * self.z[0] + t * self.z[1])[None])[0]
        maps, textures = self.maps, {}
        for p in np.flatnonzero(sample.exists):
            p = int(p)
            if p in maps[0] and p in maps[1]:
                have = (maps[0][p], maps[1][p])
            elif p in maps[0] or p in maps[1]:
                one = (maps[0] if p in maps[0] else maps[1])[p]
                have = (one, one)
            else:
                have = (maps[0][0], maps[1][0])  # neither shape has it: the blended seed texture
            z_top = (1 - t) * have[0][0] + t * have[1][0]
            z_bottom = (1 - t) * have[0][1] + t * have[1][1]
            textures[p] = {"patches": np.asarray(_decode_z_e(*self._graph, z_top, z_bottom))}
        parts = textured_parts(sample.shape.vertices, textures, self.run.category.name, self.run.l)
        return TexturedShape(step_name(k), parts, structure_record(sample, self.run.part_names), textures, sample)


def load_run(workdir: str | Path, *, vgg16: str | Path | None = None) -> Run:
    """Load a trained run for inference: the PartVAEs and the SP-VAE (required), and the TextureVAE and the
    four priors when they are trained. vgg16: the local VGG16 weights file the run was encoded with, if it was.
    TmnetError naming the missing file when the run is incomplete."""
    layout = RunLayout(workdir)
    if not layout.root.is_dir():
        raise TmnetError(f"{layout.root}: no such run folder")
    geometry = GeometryModel.load(workdir)
    texture_stages = (TEXTURE_VAE, *(prior_stage(*p) for p in PRIOR_ORDER))
    if all(layout.has_stage(s) for s in texture_stages) and (layout.encoded_dir / INDEX).exists():
        return Run(workdir, geometry, TextureModel.load(workdir, vgg16=vgg16))
    if layout.has_stage(TEXTURE_VAE):
        texture_vae, config, _ = load_texture_vae(workdir)
        return Run(workdir, geometry, texture_vae=texture_vae, l=config.l)
    return Run(workdir, geometry)
