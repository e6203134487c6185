"""`load_run` and `Run`: a trained run's models, for generation, texturing and interpolation."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from tmnet_jax.data.raw import load_raw_shape
from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.geometry.assembly import mirror_sources, symmetric_pairs
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.shape import build_box_shape
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.inference.interpolation import Interpolation, read_prepared_shape
from tmnet_jax.inference.shapes import BoxedInput, TexturedShape, sample_name, structure_record
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.runs.encoded import INDEX
from tmnet_jax.runs.layout import TEXTURE_VAE, RunLayout, prior_stage
from tmnet_jax.runs.priors import SEED, PriorPlan
from tmnet_jax.runs.restore import load_texture_vaes
from tmnet_jax.runs.shipped import resolve_run
from tmnet_jax.sampling.geometry import GeneratedGeometry, GeometryModel
from tmnet_jax.sampling.options import SamplingOptions
from tmnet_jax.sampling.textures import (
    TextureModel,
    geometry_vectors,
    hole_counts,
    textured_parts,
    transparent_fractions,
)


class Run:
    """A trained run's models (see `load_run`). geometry: the PartVAEs and the SP-VAE; textures: the
    TextureVAEs and the priors (None when the run has no trained priors); texture_vaes: the
    TextureVAEs (also without priors, for interpolation)."""

    def __init__(
        self,
        workdir: str | Path,
        geometry: GeometryModel,
        textures: TextureModel | None = None,
        texture_vaes: TextureVAEs | None = None,
        l: int | None = None,
    ):
        self.workdir, self.geometry, self.textures = Path(workdir), geometry, textures
        self.texture_vaes = textures.texture_vaes if textures is not None else texture_vaes
        self.l = textures.config.l if textures is not None else l  # atlas patch size in texels
        self.category = get_category(geometry.config.category)

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(self.category.parts)

    def require_textures(self) -> TextureModel:
        """The run's TextureModel; TmnetError naming the missing texture stages when it has none."""
        if self.textures is None:
            layout = RunLayout(self.workdir)
            missing = [s for s in texture_stages(layout, self.geometry.config) if not layout.has_stage(s)]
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
        assert self.l is not None  # set with the run's textures
        parts = textured_parts(vertices, drawn, self.category.name, self.l)
        names = self.part_names
        record = record | {
            "transparent": transparent_fractions(drawn, self.category.name),
            "holes": hole_counts(drawn, self.category.name),
            "texture_from": {names[t]: names[s] for t, s in shared.items()},
        }
        return TexturedShape(name, parts, record, drawn, geometry)

    def _shared(self, shared: dict[int, int], present) -> dict[int, int]:
        """Which present parts take another's texture: mirror partners (target -> source) with the seed part always
        a source (in a pair that holds the seed part, the partner takes the seed's texture), and every part whose
        prior was not trained (a per-part prior without training data) takes the seed's."""
        assert self.textures is not None  # called after require_textures
        seed = self.textures.plan.seed
        out = {(s if t == seed else t): (t if t == seed else s) for t, s in shared.items()}
        out = {t: s for t, s in out.items() if self.textures.has_prior(s) or s == seed}
        untrained = {int(p): seed for p in present if p != seed and p not in out and not self.textures.has_prior(p)}
        return out | untrained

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

    def generate_one(self, k: int, seed: int = 0, options: SamplingOptions = SamplingOptions()) -> TexturedShape:
        """Textured shape k of `seed`: SP-VAE draw (seed, k) -> geometry -> seed part's priors -> TextureVAE
        decoder -> seed texture features -> the other parts' priors, with texture key fold_in(key(seed), k)."""
        return self.generate_batch([k], seed, options)[0]

    def generate_batch(
        self, ks: list[int], seed: int = 0, options: SamplingOptions = SamplingOptions()
    ) -> list[TexturedShape]:
        """Textured shapes ks of `seed`, their textures drawn together (every shape's seed part in one batch per
        level, then all their other parts): each equals `generate_one(k)`, whatever it is batched with."""
        textures = self.require_textures()
        samples, vectors, shared = [], [], []
        for k in ks:
            z = self.geometry.sample_latents(1, seed=seed, temperature=options.geometry_temperature, start=k)
            sample = self.geometry.decode(z)[0]
            geometry = geometry_vectors(
                textures.config.prior_geometry, sample.exists, sample.part_latents, sample.features, sample.structure
            )
            mirrored = mirror_sources(sample.shape.pairs, sample.shape.exists) if options.share_mirrored else {}
            samples.append(sample)
            vectors.append(geometry)
            shared.append(self._shared(mirrored, geometry))
        keys = [jax.random.fold_in(jax.random.key(seed), k) for k in ks]
        drawn = textures.sample_shapes(vectors, keys, options.temperature, shared)
        return [
            self._textured(
                sample_name(seed, k),
                sample.shape.vertices,
                textures_k,
                structure_record(sample, self.part_names),
                shared_k,
                sample,
            )
            for k, sample, textures_k, shared_k in zip(ks, samples, drawn, shared)
        ]

    def generate(
        self, num: int, seed: int = 0, options: SamplingOptions = SamplingOptions(), batch: int = 1
    ) -> list[TexturedShape]:
        """Textured shapes 0 .. num - 1 of `seed` (see `generate_one`), `batch` shapes drawn at a time."""
        out = []
        for start in range(0, num, batch):
            out += self.generate_batch(list(range(start, min(num, start + batch))), seed, options)
        return out

    # -- texturing a given shape ------------------------------------------------------------------
    def boxed_input(self, shape_dir: str | Path) -> BoxedInput:
        """A raw shape folder (one mesh per part, named after the category's part list) in the box
        representation: registration, ACAP features, structure codes, PartVAE latents."""
        shape_dir = Path(shape_dir)
        meshes = load_raw_shape(shape_dir, self.category.name)
        seed = PriorPlan.of(self.textures.config if self.textures is not None else self.geometry.config).seed_name
        if seed not in meshes:
            raise ShapeError(f"{shape_dir}: no {seed} part; the seed part's texture conditions every other part")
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
        by_index = {self.category.part_index(name): mesh for name, mesh in meshes.items()}
        return BoxedInput(
            shape_dir.name,
            exists,
            vertices,
            features,
            boxed.structure,
            vaes.encode(features, exists),
            seconds,
            dict(sorted(by_index.items())),
        )

    def texture_one(
        self,
        shape: BoxedInput,
        k: int,
        seed: int = 0,
        options: SamplingOptions = SamplingOptions(),
        guide: np.ndarray | None = None,
    ) -> TexturedShape:
        """Texture k of a given shape (texture key fold_in(key(seed), k)), on the shape's own boxes; guide: the
        part crops (n, S, S, 4) of a guide image for a run with image-guided priors (None: unguided), followed
        with classifier-free guidance of strength `options.guidance` (0: plain conditional sampling)."""
        textures = self.require_textures()
        vectors = geometry_vectors(
            textures.config.prior_geometry, shape.exists, shape.latents, shape.features, shape.structure
        )
        pairs = symmetric_pairs(shape.structure, shape.exists)
        shared = self._shared(mirror_sources(pairs, shape.exists) if options.share_mirrored else {}, vectors)
        images = textures.image_inputs(guide) if textures.image_guided else None
        if guide is not None and images is None:
            raise TmnetError(
                f"{self.workdir}: its priors are not image-guided; train a run with --set image_condition.enabled=true"
            )
        key = jax.random.fold_in(jax.random.key(seed), k)
        guidance = options.guidance if guide is not None else 0.0
        drawn = textures.sample_shape(vectors, key, options.temperature, shared, images, guidance)
        layout = StructureLayout(self.category.num_parts)
        structure = {
            self.category.parts[i]: {"center": shape.structure[i, layout.center].tolist()}
            for i in np.flatnonzero(shape.exists)
        }
        return self._textured(f"{shape.name}_{k}", shape.vertices, drawn, {"parts": structure}, shared)

    def texture(
        self, shape_dir: str | Path, num: int, seed: int = 0, options: SamplingOptions = SamplingOptions()
    ) -> list[TexturedShape]:
        """`num` textures of the shape in a raw shape folder (see `boxed_input`, `texture_one`)."""
        if num < 1:
            raise ShapeError(f"--num must be at least 1, got {num}")
        shape = self.boxed_input(shape_dir)
        return [self.texture_one(shape, k, seed, options) for k in range(num)]

    # -- interpolation ----------------------------------------------------------------------------
    def interpolation(self, a: str | Path, b: str | Path) -> Interpolation:
        """The two ends of an interpolation: prepared shape folders (DATASET/shapes/<name>)."""
        if self.texture_vaes is None:
            raise TmnetError(f"{self.workdir}: no trained TextureVAE; run `tmnet train texture-vae`")
        assert self.l is not None  # set with the TextureVAEs (load_run)
        return Interpolation(self, [read_prepared_shape(p, self.category.name, self.l, self.workdir) for p in (a, b)])

    def interpolate(self, a: str | Path, b: str | Path, steps: int) -> list[TexturedShape]:
        """`steps` shapes from a (t = 0) to b (t = 1), both ends included (see `Interpolation`)."""
        if steps < 2:
            raise ShapeError(f"--steps must be at least 2 (the two ends), got {steps}")
        ends = self.interpolation(a, b)
        return [ends.at(k, t) for k, t in enumerate(np.linspace(0.0, 1.0, steps))]


def texture_stages(layout: RunLayout, config) -> list[str]:
    """The texture stages a run needs for textured results: the TextureVAE and the priors of its plan (read from
    the top seed prior's config once it exists, else from `config`); per-part priors are optional (a part
    without training data has none)."""
    seed_prior = prior_stage("top", SEED)
    if layout.has_stage(seed_prior):
        config = layout.read_stage_config(seed_prior)
    plan = PriorPlan.of(config)
    keys = [SEED] if plan.per_part else list(plan.keys)
    return [TEXTURE_VAE, *(prior_stage(level, key) for key in keys for level in plan.levels)]


def load_run(workdir: str | Path, *, vgg16: str | Path | None = None, priors: bool = True) -> Run:
    """Load a trained run for inference: the PartVAEs and the SP-VAE (required), and the TextureVAE and the
    four priors when they are trained. vgg16: the local VGG16 weights file the run was encoded with, if it was;
    priors=False skips the priors (interpolation needs only the TextureVAE). TmnetError naming the missing file
    when the run is incomplete. workdir may name a shipped run ("demo-chair", `tmnet_jax.runs.shipped`)."""
    workdir = resolve_run(workdir)
    layout = RunLayout(workdir)
    if not layout.root.is_dir():
        raise TmnetError(f"{layout.root}: no such run folder")
    geometry = GeometryModel.load(workdir)
    stages = texture_stages(layout, geometry.config)
    imported = layout.import_path(prior_stage("top", SEED)).exists()  # imported priors need no encoded data set
    if priors and all(layout.has_stage(s) for s in stages) and ((layout.encoded_dir / INDEX).exists() or imported):
        return Run(workdir, geometry, TextureModel.load(workdir, vgg16=vgg16))
    if layout.has_stage(TEXTURE_VAE):
        texture_vaes, config = load_texture_vaes(workdir)
        return Run(workdir, geometry, texture_vaes=texture_vaes, l=config.l)
    return Run(workdir, geometry)
