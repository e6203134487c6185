"""`EvalConfig`: every setting of a run's evaluation (`tmnet eval`), written once.

The command line takes its defaults from here, `tmnet reproduce` holds one per scale, and the report records
the one it was measured under. Kept free of jax so that the command line can read it without loading jax.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from tmnet_jax.errors import ShapeError
from tmnet_jax.sampling.options import SamplingOptions


@dataclass(frozen=True)
class EvalConfig:
    """views, size: the render protocol (views around the shape, pixels); max_shapes: test shapes evaluated (None:
    all); generated: shapes generated for FID / KID, novelty, part consistency and holes; diversity_shapes,
    diversity_k, diversity_size: test shapes textured for diversity, textures per shape, render size (at most
    `size`); guided_shapes, guided_k: image-guided runs' held-out shapes and samples per shape (guided and unguided
    each); holes_k: textures per held-out holey shape; fid_reference: training shapes rendered for FID / KID (None:
    all; a seeded random subset when fewer); seed: of generated shapes and sampled textures; sampling: how every
    result is drawn (its guidance applies to the guided samples)."""

    views: int = 12
    size: int = 256
    max_shapes: int | None = None
    generated: int = 32
    diversity_shapes: int = 4
    diversity_k: int = 4
    diversity_size: int = 128
    guided_shapes: int = 8
    guided_k: int = 4
    holes_k: int = 4
    fid_reference: int | None = None
    seed: int = 0
    sampling: SamplingOptions = field(default_factory=SamplingOptions)

    def __post_init__(self):
        counts = ("views", "size", "generated", "diversity_shapes", "diversity_size", "guided_shapes", "guided_k")
        for name in (*counts, "holes_k"):
            if int(getattr(self, name)) < 1:
                raise ShapeError(f"eval {name} must be at least 1, got {getattr(self, name)}")
        if self.diversity_k < 2:
            raise ShapeError(f"eval diversity_k must be at least 2 (diversity compares pairs), got {self.diversity_k}")
        for name in ("max_shapes", "fid_reference"):
            if getattr(self, name) is not None and getattr(self, name) < 1:
                raise ShapeError(f"eval {name} must be at least 1 or None, got {getattr(self, name)}")

    @property
    def diversity_render_size(self) -> int:
        """The diversity renders' size in pixels: diversity_size, at most size."""
        return min(self.size, self.diversity_size)

    def record(self) -> dict:
        """The settings as the report records them."""
        return asdict(self)
