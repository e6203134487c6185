"""The shipped demo run: 200 procedural chairs at l = 64, the tiny networks, every stage stopped early on its
held-out loss.

Built with the commands in docs/training.md#the-shipped-demo-run (recorded in the shipped run's
provenance.json); docs/results.md#the-shipped-demo-run has the sweep that chose it.
"""

from dataclasses import replace

from tmnet_jax.configs import tiny
from tmnet_jax.data.image_condition import ImageConditionConfig
from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.runs.config import RunConfig, StageConfig


def get_config() -> RunConfig:
    """tiny's networks (PartVAE latent 32: half the shipped size), longer schedules with early stopping, and
    image-guided top priors."""
    base = tiny.get_config()
    return replace(
        base,
        name="demo_chair",
        part_vae=PartVAEConfig(conv="sdm", channels=(9, 9), latent=32, recon_weight=1.0, kl_weight=1e-3),
        part_vae_train=StageConfig(
            batch_size=16, steps=1000, log_every=25, checkpoint_every=250, keep_checkpoints=2, eval_every=50, patience=4
        ),
        sp_vae_train=StageConfig(
            batch_size=16,
            steps=2000,
            log_every=50,
            checkpoint_every=500,
            keep_checkpoints=2,
            eval_every=100,
            patience=4,
        ),
        # dead_fraction 0.1: without it the top codebook collapsed to 3.4 codes in use (perplexity, of 64) within
        # 225 steps on these 200 chairs and never recovered (docs/results.md#the-shipped-demo-run)
        texture_vae=replace(base.texture_vae, dead_fraction=0.1),
        texture_train=StageConfig(
            batch_size=8, steps=2500, log_every=25, checkpoint_every=250, keep_checkpoints=2, eval_every=125, patience=4
        ),
        prior_top_train=StageConfig(
            batch_size=8, steps=1200, log_every=20, checkpoint_every=200, keep_checkpoints=2, eval_every=40, patience=5
        ),
        prior_bottom_train=StageConfig(
            batch_size=8, steps=1500, log_every=25, checkpoint_every=250, keep_checkpoints=2, eval_every=50, patience=4
        ),
        image_condition=ImageConditionConfig(enabled=True),
    )
