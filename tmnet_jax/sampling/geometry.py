"""Sampling and decoding shape geometry: SP-VAE latent -> structure + part latents -> PartVAE
decoders -> ACAP features -> vertices -> an assembled structured mesh (untextured boxes).

`GeometryModel.load(RUN)` reads only RUN/part_vae/ and RUN/sp_vae/ (model
parameters, the feature normaliser, the SP-VAE statistics), so it works in a
fresh process without the data set. Decoding a latent:

1. the SP-VAE decoder gives every part's existence probability, structure code
   and PartVAE latent; parts with probability > 0.5 exist (the seed part always
   does: every other part's texture is conditioned on it), binary entries are
   thresholded at 0.5;
2. each existing part's group PartVAE decodes its features; features ->
   vertices (`reconstruct_vertices`) with the part's vertex mean at its decoded
   center;
3. `tmnet_jax.geometry.assembly.assemble`: symmetric pairs are made exact
   mirror images (the lower-index part mirrored) and parts resting on the floor
   are moved to a common floor level.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import jax
import numpy as np

from tmnet_jax.geometry.assembly import AssembledShape, assemble
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.models.part_vaes import PartVAEs
from tmnet_jax.models.sp_vae import SPVAE, ShapeCode, decode_shapes, encode_shapes
from tmnet_jax.runs.config import RunConfig
from tmnet_jax.runs.priors import PriorPlan
from tmnet_jax.runs.restore import load_part_vaes, load_sp_vae


@dataclass(frozen=True, eq=False)
class GeneratedGeometry:
    """One decoded shape.

    structure: (n, 2n+9) structure code, binary entries 0 / 1; exists (n,) bool;
    part_latents (n, d); features (n, N, 9) normalised ACAP features (zeros for
    absent parts); raw_vertices (n, N, 3) the decoded parts before assembly;
    shape: the assembled parts (`AssembledShape`, vertices in world units).
    """

    structure: np.ndarray
    exists: np.ndarray
    part_latents: np.ndarray
    features: np.ndarray
    raw_vertices: np.ndarray
    shape: AssembledShape


@dataclass
class GeometryModel:
    """The trained PartVAEs and SP-VAE of a run."""

    part_vaes: PartVAEs
    sp_vae: SPVAE
    config: RunConfig

    @classmethod
    def load(cls, workdir: str | Path) -> "GeometryModel":
        """Both stages of RUN (parameters and statistics only); works in a fresh process."""
        part_vaes = load_part_vaes(workdir)
        sp_vae, config, _ = load_sp_vae(workdir)
        return cls(part_vaes, sp_vae, config)

    @property
    def latent(self) -> int:
        return self.sp_vae.config.latent

    def sample_latents(self, num: int, seed: int = 0, temperature: float = 1.0, start: int = 0) -> np.ndarray:
        """(num, L) draws from the SP-VAE prior N(0, temperature^2 I): sample k (from `start`) depends
        only on (seed, k), so a run of 100 and a run of 10 share their first 10 shapes."""
        key = jax.random.key(seed)
        z = [jax.random.normal(jax.random.fold_in(key, k), (self.latent,)) for k in range(start, start + num)]
        return np.stack([np.asarray(x) for x in z]) * float(temperature) if z else np.zeros((0, self.latent))

    def encode(self, part_latents: np.ndarray, structure: np.ndarray) -> np.ndarray:
        """Part latents (B, n, d) and structure codes (B, n, 2n+9) -> SP-VAE posterior means (B, L)."""
        return encode_shapes(self.sp_vae, part_latents, structure)

    def decode(self, z: np.ndarray, *, mirror: bool = True, floor: bool = True) -> list[GeneratedGeometry]:
        """Shape latents (B, L) -> B decoded shapes (see the module docstring)."""
        code = decode_shapes(self.sp_vae, np.asarray(z, np.float32).reshape(-1, self.latent))
        return [self.decode_code(code, b, mirror=mirror, floor=floor) for b in range(code.exists.shape[0])]

    def decode_code(self, code: ShapeCode, index: int, *, mirror: bool = True, floor: bool = True) -> GeneratedGeometry:
        """Entry `index` of a batched ShapeCode -> GeneratedGeometry."""
        category = get_category(self.config.category)
        layout = StructureLayout(category.num_parts)
        structure = np.array(code.structure[index], np.float64)
        binary = layout.binary_mask()
        structure[:, binary] = (structure[:, binary] > 0.5).astype(np.float64)
        modelled = np.zeros(category.num_parts, bool)
        modelled[list(self.part_vaes.part_group)] = True
        exists = (structure[:, layout.exists] > 0.5) & modelled
        seed = PriorPlan.of(self.config).seed
        exists[seed] |= modelled[seed]  # the seed part: the other parts' textures are conditioned on it
        structure[:, layout.exists] = exists
        structure[~exists] = 0.0
        latents = np.where(exists[:, None], code.latents[index], 0.0).astype(np.float32)
        features = self.part_vaes.decode(latents, exists)
        raw = self.part_vaes.vertices(features, structure[:, layout.center], exists)
        shape = assemble(raw, exists, structure, template_box(category.name), mirror=mirror, floor=floor)
        return GeneratedGeometry(structure, exists, latents, features, raw, shape)
