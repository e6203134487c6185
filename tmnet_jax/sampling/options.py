"""`SamplingOptions`: how a run draws its results, one frozen value that the CLI builds and every job passes on.

Kept free of jax so that the command line can read the defaults without loading it.
"""

from __future__ import annotations

from dataclasses import dataclass

from tmnet_jax.errors import ShapeError

# classifier-free guidance of a guide image (`tmnet texture --guidance`): off by default, the paper's plain
# conditional sampling. It brought the fig-16 run's samples closer to the guide (Lab EMD 25.6 -> 23.5 at 2) and
# the demo's run further away (28.5 -> 30.3), docs/image-guided.md
DEFAULT_GUIDANCE = 0.0


@dataclass(frozen=True)
class SamplingOptions:
    """temperature: the texture priors' softmax temperature (> 0; 1 draws from the model); geometry_temperature:
    the scale of the SP-VAE prior draws of generated shapes (> 0); guidance: classifier-free guidance strength of
    a guide image (>= 0; used only when there is one); share_mirrored: the second part of each mirror pair takes
    its partner's texture (the paper samples every part on its own: False)."""

    temperature: float = 1.0
    geometry_temperature: float = 1.0
    guidance: float = DEFAULT_GUIDANCE
    share_mirrored: bool = True

    def __post_init__(self):
        for name in ("temperature", "geometry_temperature"):
            if not float(getattr(self, name)) > 0.0:
                raise ShapeError(f"{name} must be > 0, got {getattr(self, name)}")
        if not float(self.guidance) >= 0.0:
            raise ShapeError(f"guidance must be >= 0, got {self.guidance}")

    def record(self) -> dict:
        """The options as written into summaries and reports."""
        return {
            "temperature": self.temperature,
            "geometry_temperature": self.geometry_temperature,
            "guidance": self.guidance,
            "share_mirrored": self.share_mirrored,
        }
