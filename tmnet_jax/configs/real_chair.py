"""Real chairs, tens of them (the Sweet Home 3D chairs at l = 64): the tiny networks made smaller, with a
stronger KL, and every stage stopped early on its held-out loss.

Prepare the data with augmentation (a mirrored and a rescaled copy of every training chair), e.g.
`tmnet data prepare RAW --category chair --l 64 --test-fraction 0.15 --mirror --scale 0.92,1,1.08`;
docs/training.md#small-real-data-sets says why each change is there.
"""

from dataclasses import replace

from tmnet_jax.configs import tiny
from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.runs.config import RunConfig, StageConfig


def get_config() -> RunConfig:
    base = tiny.get_config()
    return replace(
        base,
        name="real_chair",
        # latent 32 instead of 64: on the 51 Sweet Home 3D chairs the held-out vertex error was 13.5 % at
        # latent 32 / KL 1e-3, 14.7 % at 16 / 1e-2, 14.1 % at 16 / 1e-1 (docs/results.md#all-the-real-chairs)
        part_vae=PartVAEConfig(conv="sdm", channels=(9, 9), latent=32, recon_weight=1.0, kl_weight=1e-3),
        # decoupled weight decay 1.0 (times the learning rate per step): held-out error 12.0 % instead of 13.4 %
        part_vae_optimizer=replace(base.part_vae_optimizer, name="adamw", weight_decay=1.0),
        part_vae_train=StageConfig(
            batch_size=16, steps=800, log_every=25, checkpoint_every=200, keep_checkpoints=2, eval_every=25, patience=6
        ),
        # latent 32: the geometry chain's autoencoding SSIM 0.837 instead of 0.830 at 16, 0.844 with the weight decay
        sp_vae=SPVAEConfig(hidden=(128, 64), latent=32, kl_weight=1.0, binary_weight=10.0),
        sp_vae_train=StageConfig(
            batch_size=16, steps=1500, log_every=50, checkpoint_every=500, keep_checkpoints=2, eval_every=50, patience=6
        ),
        texture_vae=TextureVAEConfig(
            hidden=(32, 64), top_downsamples=1, res_channels=32, res_blocks=2, n_codes=64, code_dim=32, hole_weight=4.0
        ),
        texture_train=StageConfig(
            batch_size=8, steps=1000, log_every=25, checkpoint_every=250, keep_checkpoints=2, eval_every=50, patience=4
        ),
        prior_top=replace(base.prior_top, channel=32, res_channel=32, n_head=2, dropout=0.3, cond_hidden=(64, 32)),
        prior_bottom=replace(base.prior_bottom, channel=32, res_channel=32, cond_res_channel=32, dropout=0.3),
        prior_top_train=StageConfig(
            batch_size=8, steps=400, log_every=10, checkpoint_every=200, keep_checkpoints=2, eval_every=20, patience=5
        ),
        prior_bottom_train=StageConfig(
            batch_size=8, steps=400, log_every=10, checkpoint_every=200, keep_checkpoints=2, eval_every=20, patience=5
        ),
    )
