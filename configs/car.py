"""Car: the paper's sizes (DESIGN.md 5) with RGB textures (cars have no holes): 3 channels."""

from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.train.config import OptimizerConfig, RunConfig, StageConfig


def get_config() -> RunConfig:
    return RunConfig(
        name="car",
        category="car",
        l=256,
        texture_vae=TextureVAEConfig(channels=3),
        texture_train=StageConfig(batch_size=120, steps=400_000, log_every=100, checkpoint_every=5000, keep_checkpoints=3),
        texture_optimizer=OptimizerConfig(learning_rate=3e-4),
    )
