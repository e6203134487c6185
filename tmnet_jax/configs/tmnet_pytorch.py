"""The authors' PyTorch networks (IGLICT/TM-NET), for their checkpoints (tmnet import-checkpoint --from tmnet-pytorch).

Every network is the authors' exactly: the VQ-VAE-2 with its in-place ReLU residual blocks, the priors with their
quantised condition and in-place ELU, the GeoVAE's graph convolutions with self-loop weight 2 and ReLU, the SP-VAE
with BatchNorm, a sigmoid mean and a tanh output (docs/reference.md). Training schedules are the paper's; the
reference-only parts (the quantised condition, the SP-VAE's BatchNorm) are refused by `tmnet train`.
Chair by default: `--set category=table` etc. for the other categories.
"""

import dataclasses

from tmnet_jax.models.convert.geometry import AUTHORS_PART_VAE, AUTHORS_SP_VAE
from tmnet_jax.models.pixelsnail import preset_config
from tmnet_jax.models.texture_vae import texture_vae_preset
from tmnet_jax.runs.config import RunConfig, paper_config


def get_config() -> RunConfig:
    return dataclasses.replace(
        paper_config("chair"),
        name="tmnet-pytorch",
        part_vae=AUTHORS_PART_VAE,
        sp_vae=AUTHORS_SP_VAE,
        texture_vae=texture_vae_preset("tmnet-pytorch"),
        prior_top=preset_config("tmnet-pytorch-top-seed"),
        prior_bottom=preset_config("tmnet-pytorch-bottom"),
        others_priors="per_part",
        # their priors see the part's geometry latent alone, the other parts' [VGG16 logits, geometry]
        prior_geometry="latent",
        prior_condition_order="texture_first",
    )
