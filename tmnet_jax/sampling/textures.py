"""Sampling part textures: the seed part first, then every other part conditioned on it.

`TextureModel.load(RUN)` reads RUN/texture_vae (one model, or one per part), RUN/encoded/index.json and the
prior stages of the run's `PriorPlan` (model parameters only). For one shape, given
each present part's geometry vector (`tmnet_jax.data.conditions.part_geometry`):

1. seed part (the plan's, by default the category's first): top map ~ PixelSNAIL
   top/seed (condition: its geometry), bottom map ~ bottom/seed (condition: that
   top map), patches = TextureVAE decoder;
2. seed texture features: the decoded patches re-encoded by the TextureVAE
   (pooled z_e, as `tmnet encode` computes them on real patches), or the VGG16
   logits when the run was encoded with VGG16 weights (pass the same file);
3. the other parts, one batch per prior (one batch in all with the shared prior):
   top ~ top/<key> (condition: [geometry, seed texture features], or geometry
   alone when the run's priors were trained without the seed texture),
   bottom ~ bottom/<key>, decoded.

Image-guided runs (`image_condition`): each top prior is an `ImagePrior`; its condition ends with the features
of the part's crop of a guide image (`tmnet_jax.data.image_condition.part_crops`; `image_inputs` turns crops
into what the prior takes), or of a zero crop when there is no guide (unguided sampling, trained for).

Keys: the seed part draws from fold_in(key, 0), the n-th prior of the other
parts from fold_in(key, 1 + n) (each level from sub-key 0 / 1 of those, row r of a
batch from fold_in(sub-key, r)), so a shape's textures are a function of (key,
geometry, temperature), also when `sample_shapes` draws several shapes in one batch.

`textured_parts` turns sampled patches into textured box meshes.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np
from flax import nnx

from tmnet_jax.data.conditions import prior_condition
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import read_json
from tmnet_jax.geometry.box import patches_to_atlas, template_box, texels_to_uint8, transparent_fraction
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.export import box_part_mesh
from tmnet_jax.geometry.holes import hole_count
from tmnet_jax.geometry.textured import TexturedMesh
from tmnet_jax.models.image_prior import ImagePrior, vgg16_image_features
from tmnet_jax.models.pixelsnail import PixelSNAIL
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.encoded import INDEX, read_index
from tmnet_jax.runs.layout import RunLayout, prior_stage
from tmnet_jax.runs.priors import SEED, PriorPlan
from tmnet_jax.runs.restore import load_prior, load_texture_vaes
from tmnet_jax.runs.sources import blank_image
from tmnet_jax.sampling.phase import add_time, draw_phase


@dataclass
class TextureModel:
    """The TextureVAEs and the priors of a run: priors[(level, key)] for every (level, key) of `plan.order()`."""

    texture_vaes: TextureVAEs
    priors: dict[tuple[str, str], PixelSNAIL | ImagePrior]
    config: RunConfig
    feature_kind: str
    vgg16: nnx.Module | None = None

    @property
    def plan(self) -> PriorPlan:
        return PriorPlan.of(self.config)

    @classmethod
    def load(cls, workdir: str | Path, vgg16: str | Path | None = None) -> "TextureModel":
        """Every texture stage of RUN (parameters only); vgg16: the weights file the run was encoded with (or its
        image-guided priors were trained with), if any."""
        texture_vaes = load_texture_vaes(workdir)[0]
        seed_top, config, _ = load_prior(workdir, "top", SEED)
        layout = RunLayout(workdir)
        priors = {
            (level, key): seed_top if (level, key) == ("top", SEED) else load_prior(workdir, level, key)[0]
            for level, key in PriorPlan.of(config).order()
            if key == SEED or layout.has_stage(prior_stage(level, key))  # a per-part prior may have no data
        }
        kind = texture_feature_kind(workdir)
        extractor = None
        image = config.image_condition
        if kind == "vgg16" or (image.enabled and image.features == "vgg16"):
            if vgg16 is None:
                what = "texture" if kind == "vgg16" else "guide image"
                raise TmnetError(
                    f"{workdir}: the priors were trained on VGG16 {what} features; pass the same weights (--vgg16)"
                )
            from tmnet_jax.models.vgg16 import VGG16Config, load_vgg16

            extractor = load_vgg16(vgg16, VGG16Config())
        return cls(texture_vaes, priors, config, kind, extractor)

    def has_prior(self, part: int) -> bool:
        """Whether the run has the priors that draw part index `part` (a per-part prior is not trained for a part
        that no training shape has; `sample_shape` needs such a part in `shared`)."""
        key = self.plan.key_of(part)
        return all((level, key) in self.priors for level in self.levels)

    @property
    def levels(self) -> tuple[str, ...]:
        """The index-map levels, coarsest first (top, bottom; top, middle, bottom for atlases)."""
        return self.texture_vaes.config.levels

    def decode(self, maps: tuple[np.ndarray, ...], parts) -> np.ndarray:
        """Index maps per level (P, H, W) as stored (`TextureVAEConfig.map_shapes`) of part indices `parts` (P,)
        -> patches (P, 6, l, l, C) in [-1, 1], each part by its TextureVAE."""
        return self.texture_vaes.decode(maps, parts)

    def seed_features(self, patches: np.ndarray, part: int) -> np.ndarray:
        """Seed texture features (P, F) of patches (P, 6, l, l, C) in [-1, 1] of part index `part`, as the priors
        were trained on."""
        return self.texture_vaes.features(patches, [part] * len(patches), self.vgg16)

    @property
    def image_guided(self) -> bool:
        """Whether the top priors take a guide image (the run's `image_condition`)."""
        return self.config.image_condition.enabled

    def image_inputs(self, crops: np.ndarray | None) -> np.ndarray | None:
        """What the image-guided priors take for every part: crops (n, S, S, 4) of a guide image
        (`part_crops`; None: no guide, zero crops) -> (n, S, S, 4), or the crops' VGG16 logits (n, 1000) for a
        run trained on VGG16 image features. None for a run without image-guided priors."""
        image = self.config.image_condition
        if not image.enabled:
            return None
        n = len(self.plan.parts)
        if crops is None:
            return np.stack([blank_image(image)] * n)
        if crops.shape != (n, image.crop, image.crop, 4):
            raise TmnetError(f"guide crops must be ({n}, {image.crop}, {image.crop}, 4), got {crops.shape}")
        if image.features == "vgg16":
            return vgg16_image_features(self.vgg16, crops)
        return crops.astype(np.float32)

    def _draw(
        self,
        key_name: str,
        cond: np.ndarray,
        groups: list[tuple[jax.Array, int]],
        parts: list[int],
        temperature: float,
        images: np.ndarray | None = None,
        guidance: float = 0.0,
        timings: dict[str, float] | None = None,
    ) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
        """(index maps per level, decoded patches) of len(cond) rows of part indices `parts`, one compiled
        program (`phase.draw_phase`): each level's prior conditioned on the level above (the top on `cond`, and
        on `images` (one image input per row) when it is image-guided, with classifier-free guidance of
        strength `guidance` against the same rows without an image). The rows come in groups (call key, rows),
        one per shape: at level n, row r of a group draws with fold_in(fold_in(key, n), r), so a shape's maps do
        not depend on what it is batched with (a group of one row: that key itself, as `sample` treats a batch
        of one). timings: each level's wall seconds under "<seed|others>_<level>_s", the decode's under
        "decode_s" (the levels then run as programs of their own)."""
        phase = "seed" if key_name == SEED else "others"
        blank = None
        if guidance > 0.0 and self.image_guided:
            blank = np.stack([blank_image(self.config.image_condition)] * len(cond))
        return draw_phase(
            [self.priors[level, key_name] for level in self.levels],
            self.texture_vaes.decoders(parts),
            cond,
            groups,
            temperature,
            images,
            blank,
            guidance,
            timings,
            tuple(f"{phase}_{level}_s" for level in self.levels),
        )

    def sample_shape(
        self,
        geometry: dict[int, np.ndarray],
        key,
        temperature: float = 1.0,
        shared: Mapping[int, int] | None = None,
        images: np.ndarray | None = None,
        guidance: float = 0.0,
        timings: dict[str, float] | None = None,
    ) -> dict[int, dict]:
        """Textures of one shape: geometry maps present part index -> geometry vector (G,) (the run's seed
        part, `plan.seed`, must be present). Returns part -> {"patches" (6, l, l, C) in [-1, 1],
        and each level's index map: "top", "bottom" ("middle" too for atlases)}.

        shared: part -> another present part whose texture it reuses instead of sampling its own
        (the mirror partner of a symmetric pair, so that both legs of a pair match).
        images: image-guided runs: every part's image input (`image_inputs`; None: unguided).
        guidance: classifier-free guidance strength of the image (0: plain conditional sampling, as the
        paper); it takes effect with `images` only.
        timings: if given, wall seconds are added to it per phase: "seed_top_s", "seed_bottom_s",
        "others_top_s", "others_bottom_s" (and "_middle_s" for atlases), "decode_s", "features_s"."""
        return self.sample_shapes([geometry], [key], temperature, [shared], [images], guidance, timings)[0]

    def sample_shapes(
        self,
        geometries: list[dict[int, np.ndarray]],
        keys: list,
        temperature: float = 1.0,
        shared: Sequence[Mapping[int, int] | None] | None = None,
        images: Sequence[np.ndarray | None] | None = None,
        guidance: float = 0.0,
        timings: dict[str, float] | None = None,
    ) -> list[dict[int, dict]]:
        """`sample_shape` for several shapes at once (per shape: its geometry, key, shared and images), drawn
        and decoded together: every shape's seed part in one batch per level, then for every prior of the
        other parts all the shapes' parts it draws in one batch per level. Each result equals that shape's
        `sample_shape`: a map depends only on its shape's key (`_draw`)."""
        plan, count = self.plan, len(geometries)
        seed = plan.seed
        shares = [dict(s or {}) for s in (shared or [None] * count)]
        images = list(images or [None] * count)
        if not len(keys) == len(shares) == len(images) == count:
            raise TmnetError("sample_shapes needs one key, one shared mapping and one image input per shape")
        guided = [x is not None for x in images]
        if any(guided) and not all(guided):
            raise TmnetError("sample_shapes: give every shape a guide image input, or none")
        if not all(guided):
            images, guidance = [self.image_inputs(None)] * count, 0.0
        for k in range(count):
            self._check_shape(geometries[k], shares[k])
        order = self.config.prior_condition_order

        def rows(parts_of):  # the image inputs of every shape's listed parts, stacked
            if images[0] is None:
                return None
            return np.concatenate([images[k][parts_of[k]] for k in range(count) if parts_of[k]])

        seed_cond = np.stack([prior_condition(g[seed]) for g in geometries])
        groups = [(jax.random.fold_in(key, 0), 1) for key in keys]
        seed_maps, seed_patches = self._draw(
            SEED, seed_cond, groups, [seed] * count, temperature, rows([[seed]] * count), guidance, timings
        )
        out = [
            {seed: {"patches": seed_patches[k]} | {lv: m[k] for lv, m in zip(self.levels, seed_maps)}}
            for k in range(count)
        ]
        others = [sorted(p for p in g if p != seed and p not in shares[k]) for k, g in enumerate(geometries)]
        features = None
        if any(others) and plan.seed_texture:
            start = time.perf_counter()
            features = self.seed_features(seed_patches, seed)
            add_time(timings, "features_s", start)
        # per shape, its n-th prior (in the order of its parts) draws with fold_in(key, 1 + n)
        prior_index = [{key: n for n, key in enumerate(dict.fromkeys(map(plan.key_of, o)))} for o in others]
        for prior_key in dict.fromkeys(plan.key_of(p) for o in others for p in o):
            parts = [[p for p in o if plan.key_of(p) == prior_key] for o in others]
            members = [k for k in range(count) if parts[k]]
            geometry = np.stack([geometries[k][p] for k in members for p in parts[k]])
            texture = None if features is None else np.repeat(features[members], [len(parts[k]) for k in members], 0)
            groups = [(jax.random.fold_in(keys[k], 1 + prior_index[k][prior_key]), len(parts[k])) for k in members]
            flat = [(k, p) for k in members for p in parts[k]]
            maps, patches = self._draw(
                prior_key,
                prior_condition(geometry, texture, order),
                groups,
                [p for _, p in flat],
                temperature,
                rows(parts),
                guidance,
                timings,
            )
            for row, (k, p) in enumerate(flat):
                out[k][p] = {"patches": patches[row]} | {lv: m[row] for lv, m in zip(self.levels, maps)}
        for k in range(count):
            for target, source in shares[k].items():
                out[k][target] = out[k][source]
        return out

    def _check_shape(self, geometry: dict[int, np.ndarray], shared: dict[int, int]) -> None:
        plan = self.plan
        seed = plan.seed
        if seed not in geometry:
            raise TmnetError(
                f"texturing needs the seed part ({plan.seed_name}): every other part's texture is conditioned on it"
            )
        for target, source in shared.items():
            if target == seed or target not in geometry or source not in geometry or source in shared:
                raise TmnetError(
                    f"part {target} cannot take part {source}'s texture: both must be present, the "
                    "seed part samples its own and a part that takes another's cannot pass it on"
                )
        untrained = [p for p in geometry if p not in shared and not self.has_prior(p)]
        if untrained:
            raise TmnetError(f"parts {untrained} have no trained prior: give them another part's texture (shared)")


def texture_feature_kind(workdir: str | Path) -> str:
    """The seed-texture feature a run's priors were trained on: "vgg16" or "texture_vae", as `tmnet encode` recorded
    it in RUN/encoded/index.json; for a run whose priors were imported without encoding (no index.json), "vgg16"
    when a prior for the other parts came from the authors' code (their condition holds VGG16 logits)."""
    layout = RunLayout(workdir)
    if (layout.encoded_dir / INDEX).exists():
        return read_index(layout.encoded_dir).get("texture_features", "texture_vae")
    for folder in sorted(layout.root.glob("pixelsnail_top_*")):
        record = layout.import_path(folder.name)
        if folder.name != prior_stage("top", SEED) and record.exists():
            if read_json(record, "unreadable").get("source") == "tmnet-pytorch":
                return "vgg16"
    return "texture_vae"


def geometry_vectors(
    kind: str,
    exists: np.ndarray,
    part_latents: np.ndarray | None = None,
    features: np.ndarray | None = None,
    structure: np.ndarray | None = None,
) -> dict[int, np.ndarray]:
    """Present part index -> geometry vector (`part_geometry` of `kind`) of one shape: exists (n,),
    part_latents (n, d) for "part_latent" and "latent"; normalised features (n, N, 9) and structure (n, 2n+9) for
    "descriptor"."""
    from tmnet_jax.data.conditions import part_geometry

    n = len(exists)
    out: dict[int, np.ndarray] = {}
    for index in np.flatnonzero(exists):
        p = int(index)
        if kind in ("part_latent", "latent"):
            assert part_latents is not None  # given for these kinds
            out[p] = part_geometry(kind, p, n, latent=part_latents[p])
        else:
            assert features is not None and structure is not None  # given for "descriptor"
            out[p] = part_geometry(kind, p, n, features=features[p], structure_row=structure[p])
    return out


def textured_parts(vertices: np.ndarray, textures: dict[int, dict], category: str, l: int) -> dict[str, TexturedMesh]:
    """Every textured part (part index -> {"patches" (6, l, l, C) in [-1, 1]}) as its box, vertices (n, N, 3),
    with the RGBA atlas (3l, 4l) of its patches (alpha thresholded)."""
    box, part_names = template_box(category, l), get_category(category).parts
    return {
        part_names[p]: box_part_mesh(vertices[p], patches_to_atlas(texels_to_uint8(t["patches"])), box, part_names[p])
        for p, t in sorted(textures.items())
    }


def transparent_fractions(textures: dict[int, dict], category: str) -> dict[str, float]:
    """Per textured part (part index -> {"patches"}): the fraction of its six patches' texels that are
    transparent (decoded alpha <= 0), i.e. how much of the part shows holes."""
    names = get_category(category).parts
    return {
        names[p]: round(transparent_fraction(texels_to_uint8(t["patches"])), 5) for p, t in sorted(textures.items())
    }


def hole_counts(textures: dict[int, dict], category: str) -> dict[str, int]:
    """Per textured part (part index -> {"patches"} in [-1, 1]): its holes, the transparent components of its
    front patch (`tmnet_jax.geometry.holes.hole_count`: a chair back's slat gaps)."""
    names = get_category(category).parts
    return {names[p]: hole_count(t["patches"]) for p, t in sorted(textures.items())}
