"""Plane: the paper's sizes (see tmnet_jax.train.config.paper_config)."""

from tmnet_jax.train.config import RunConfig, paper_config


def get_config() -> RunConfig:
    return paper_config("plane")
