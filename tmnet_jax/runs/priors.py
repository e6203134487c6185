"""Which PixelSNAIL priors a run trains, and which of them draws each part's texture (`PriorPlan`).

The seed part's texture is sampled first, conditioned on its geometry; every other part's is
conditioned on its geometry and, unless `seed_texture_condition` is off (the ablation of the
paper's Fig 21), on the seed texture's features. Three settings of the run config decide the plan:

- `seed_part`: the seed part ("" = the category's first part; any part of the category, e.g. the
  seat instead of the back: Fig 19);
- `others_priors`: "shared", one prior for every non-seed part (this project's default), or
  "per_part", one prior per non-seed part, as the authors' code trains them;
- `seed_texture_condition`: whether the non-seed priors see the seed texture.

Each prior key has a top and a bottom stage (and a middle one between them for whole atlases): "seed",
then "others" (shared) or each non-seed part's name (per part).
"""

from __future__ import annotations

from dataclasses import dataclass

from tmnet_jax.errors import TmnetError
from tmnet_jax.geometry.categories import get_category

SEED = "seed"
OTHERS = "others"
OTHERS_PRIORS = ("shared", "per_part")
TEXTURE_VAES = ("shared", "per_part")  # RunConfig.texture_vaes: one TextureVAE for all parts, or one per part


@dataclass(frozen=True)
class PriorPlan:
    """parts: the category's part names; seed: the seed part's index; per_part: one prior per non-seed part;
    seed_texture: the non-seed priors are conditioned on the seed texture's features; levels: the index-map
    levels, coarsest first (a prior per level and key; a third, "middle", for whole atlases)."""

    parts: tuple[str, ...]
    seed: int = 0
    per_part: bool = False
    seed_texture: bool = True
    levels: tuple[str, ...] = ("top", "bottom")

    @classmethod
    def of(cls, config) -> "PriorPlan":
        """The plan of a RunConfig (its category, seed_part, others_priors, seed_texture_condition)."""
        category = get_category(config.category)
        seed = category.part_index(config.seed_part) if config.seed_part else 0
        per_part = config.others_priors == "per_part"
        return cls(category.parts, seed, per_part, config.seed_texture_condition, config.texture_vae.levels)

    @property
    def seed_name(self) -> str:
        return self.parts[self.seed]

    @property
    def keys(self) -> tuple[str, ...]:
        """The prior keys, in training order: "seed" first (the others are conditioned on its texture)."""
        others = tuple(p for i, p in enumerate(self.parts) if i != self.seed) if self.per_part else (OTHERS,)
        return (SEED, *others)

    def order(self) -> list[tuple[str, str]]:
        """(level, key) of every prior stage in training order: each key's top prior, then the ones below."""
        return [(level, key) for key in self.keys for level in self.levels]

    def condition_level(self, level: str) -> str | None:
        """The level whose map conditions `level`'s prior (the one above it); None for the top."""
        k = self.levels.index(level)
        return self.levels[k - 1] if k else None

    def key_of(self, part: int) -> str:
        """The prior key that draws part index `part`."""
        if part == self.seed:
            return SEED
        return self.parts[part] if self.per_part else OTHERS

    def members(self, key: str) -> set[int]:
        """The part indices a prior key draws; TmnetError for a key the plan has not."""
        if key not in self.keys:
            raise TmnetError(f"no prior {key!r} in this run (its priors: {', '.join(self.keys)})")
        return {i for i in range(len(self.parts)) if self.key_of(i) == key}

    def conditioned_on_seed(self, key: str) -> bool:
        """Whether prior `key`'s condition holds the seed texture's features."""
        return key != SEED and self.seed_texture
