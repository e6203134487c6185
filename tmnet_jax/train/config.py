"""Compatibility: config files written for tmnet-jax 0.1 import the config types from here.

The run configs live in `tmnet_jax.runs.config`, shared by training and inference.
"""

from tmnet_jax.runs.config import (  # noqa: F401
    ConfigError,
    OptimizerConfig,
    RunConfig,
    StageConfig,
    from_dict,
    load_config,
    override,
    paper_config,
    to_dict,
)
