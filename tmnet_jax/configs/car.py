"""Car: the paper's sizes with RGB textures (cars have no holes, so no alpha channel)."""

from tmnet_jax.runs.config import RunConfig, paper_config


def get_config() -> RunConfig:
    return paper_config("car", channels=3)
