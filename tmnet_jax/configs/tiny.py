"""Tiny run: procedural chairs at l = 64 (16 x 16 bottom and 8 x 8 top maps), small networks.

The TextureVAE stage takes about 12.5 minutes on the 2-core development CPU
(1000 steps of 8 parts); see the README for what it reaches.
"""

from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.pixelsnail import PixelSNAILConfig
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.runs.config import OptimizerConfig, RunConfig, StageConfig


def get_config() -> RunConfig:
    return RunConfig(
        name="tiny",
        category="chair",
        l=64,
        # one PartVAE per part group (back, seat, legs, arms): about 50 s each
        part_vae=PartVAEConfig(conv="sdm", channels=(9, 9), latent=64, recon_weight=1.0, kl_weight=1e-3),
        part_vae_train=StageConfig(batch_size=16, steps=600, log_every=50, checkpoint_every=300, keep_checkpoints=2),
        part_vae_optimizer=OptimizerConfig(learning_rate=2e-3, schedule="cosine", warmup_steps=20),
        # KL weight 1 (not TM-NET's 1e-3): the prior's samples then resemble the data (arms in 50 % of the
        # samples for 34 % of the training chairs, 90 % at 1e-3) at the same reconstruction Chamfer
        sp_vae=SPVAEConfig(hidden=(256, 128), latent=32, kl_weight=1.0, binary_weight=10.0),
        sp_vae_train=StageConfig(batch_size=16, steps=1500, log_every=50, checkpoint_every=500, keep_checkpoints=2),
        sp_vae_optimizer=OptimizerConfig(learning_rate=1e-3, schedule="cosine", warmup_steps=50),
        # hole_weight 4: 72 % of held-out hole texels (slat gaps) decoded transparent after 400 steps on 240
        # chairs, 0 % without it; 4 in 5 of the extra hole texels lie within 2 texels of true holes
        texture_vae=TextureVAEConfig(
            hidden=(32, 64), top_downsamples=1, res_channels=32, res_blocks=2, n_codes=64, code_dim=32, hole_weight=4.0
        ),
        texture_train=StageConfig(batch_size=8, steps=1000, log_every=10, checkpoint_every=250, keep_checkpoints=2),
        texture_optimizer=OptimizerConfig(learning_rate=1e-3, schedule="cosine", warmup_steps=50, clip_norm=1.0),
        # grids, codebook and condition sizes come from the encoded maps (48 x 8 top, 96 x 16 bottom here)
        prior_top=PixelSNAILConfig(
            channel=64,
            kernel_size=5,
            n_block=2,
            n_res_block=2,
            res_channel=64,
            attention=True,
            n_head=4,
            dropout=0.1,
            cond_hidden=(128, 64, 32),
        ),
        prior_bottom=PixelSNAILConfig(
            channel=64,
            kernel_size=5,
            n_block=2,
            n_res_block=2,
            res_channel=64,
            attention=False,
            dropout=0.1,
            cond_kind="top_map",
            top_height=48,
            top_width=8,
            height=96,
            width=16,
            n_cond_res_block=2,
            cond_res_channel=64,
        ),
        prior_top_train=StageConfig(batch_size=8, steps=300, log_every=10, checkpoint_every=200, keep_checkpoints=2),
        prior_bottom_train=StageConfig(batch_size=8, steps=300, log_every=10, checkpoint_every=200, keep_checkpoints=2),
        prior_optimizer=OptimizerConfig(learning_rate=1e-3, schedule="cosine", warmup_steps=50, clip_norm=1.0),
    )
