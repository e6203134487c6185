"""Tiny run: procedural chairs at l = 64, small networks; minutes on a 2-core CPU."""

from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.train.config import OptimizerConfig, RunConfig, StageConfig


def get_config() -> RunConfig:
    return RunConfig(
        name="tiny",
        category="chair",
        l=64,
        texture_vae=TextureVAEConfig(hidden=(16, 32, 64), top_downsamples=1, res_channels=16, res_blocks=1, n_codes=64, code_dim=32),
        texture_train=StageConfig(batch_size=4, steps=300, log_every=10, checkpoint_every=100, keep_checkpoints=2),
        texture_optimizer=OptimizerConfig(learning_rate=1e-3, clip_norm=1.0),
    )
