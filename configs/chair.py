"""Chair: the paper's sizes (DESIGN.md 5): 256 px patches -> 32 x 32 bottom and 16 x 16 top maps,
256 codes x 64 dims; TextureVAE batch 120 for 400k iterations as in the paper."""

from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.train.config import OptimizerConfig, RunConfig, StageConfig


def get_config() -> RunConfig:
    return RunConfig(
        name="chair",
        category="chair",
        l=256,
        texture_vae=TextureVAEConfig(),
        texture_train=StageConfig(batch_size=120, steps=400_000, log_every=100, checkpoint_every=5000, keep_checkpoints=3),
        texture_optimizer=OptimizerConfig(learning_rate=3e-4),
    )
