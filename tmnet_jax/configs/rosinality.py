"""rosinality's VQ-VAE-2 and PixelSNAIL defaults (vq-vae-2-pytorch: RGB 256 x 256 images, 32 x 32 top and 64 x 64
bottom maps, 512 codes), for their checkpoints (tmnet import-checkpoint --from rosinality) and for timing our
samplers on their weights (benchmarks/sampling.py --weights RUN). An image model: its priors are unconditioned (top)
and conditioned on the top map (bottom), not on part geometry.
"""

import dataclasses

from tmnet_jax.models.pixelsnail import preset_config
from tmnet_jax.models.texture_vae import texture_vae_preset
from tmnet_jax.runs.config import RunConfig, paper_config


def get_config() -> RunConfig:
    return dataclasses.replace(
        paper_config("car", channels=3),
        name="rosinality",
        texture_vae=texture_vae_preset("rosinality"),
        prior_top=preset_config("rosinality-top"),
        prior_bottom=preset_config("rosinality-bottom"),
    )
