"""Tiny run: procedural chairs at l = 64 (16 x 16 bottom and 8 x 8 top maps), small networks.

The TextureVAE stage takes about 12.5 minutes on the 2-core development CPU
(1000 steps of 8 parts); see the README for what it reaches.
"""

from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.train.config import OptimizerConfig, RunConfig, StageConfig


def get_config() -> RunConfig:
    return RunConfig(
        name="tiny",
        category="chair",
        l=64,
        texture_vae=TextureVAEConfig(hidden=(32, 64), top_downsamples=1, res_channels=32, res_blocks=2, n_codes=64, code_dim=32),
        texture_train=StageConfig(batch_size=8, steps=1000, log_every=10, checkpoint_every=250, keep_checkpoints=2),
        texture_optimizer=OptimizerConfig(learning_rate=1e-3, schedule="cosine", warmup_steps=50, clip_norm=1.0),
    )
