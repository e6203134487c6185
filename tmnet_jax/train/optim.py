"""The optax optimizer of a stage, built from its OptimizerConfig."""

from __future__ import annotations

import optax

from tmnet_jax.runs.config import ConfigError, OptimizerConfig


def learning_rate_schedule(config: OptimizerConfig, total_steps: int) -> optax.Schedule:
    """Linear warm-up to the peak rate over `warmup_steps`, then constant or cosine decay to 0 at `total_steps`."""
    peak, warmup = config.learning_rate, config.warmup_steps
    if config.schedule == "constant":
        decay = optax.constant_schedule(peak)
    elif config.schedule == "cosine":
        decay = optax.cosine_decay_schedule(peak, max(total_steps - warmup, 1))
    else:
        raise ConfigError(f"optimizer.schedule: expected 'constant' or 'cosine', got {config.schedule!r}")
    if warmup <= 0:
        return decay
    return optax.join_schedules([optax.linear_schedule(0.0, peak, warmup), decay], [warmup])


def make_optimizer(config: OptimizerConfig, total_steps: int) -> optax.GradientTransformation:
    """Global-norm clipping (when clip_norm > 0) followed by adam / adamw on the schedule."""
    schedule = learning_rate_schedule(config, total_steps)
    if config.name == "adam":
        opt = optax.adam(schedule)
    elif config.name == "adamw":
        opt = optax.adamw(schedule, weight_decay=config.weight_decay)
    else:
        raise ConfigError(f"optimizer.name: expected 'adam' or 'adamw', got {config.name!r}")
    return optax.chain(optax.clip_by_global_norm(config.clip_norm), opt) if config.clip_norm > 0 else opt
