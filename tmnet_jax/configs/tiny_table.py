"""Tiny run for procedural tables: the tiny chair config (tmnet_jax/configs/tiny.py) with the table category."""

from dataclasses import replace

from tmnet_jax.configs import tiny
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.runs.config import RunConfig


def get_config() -> RunConfig:
    """The tiny config for tables: the same sizes and steps as tiny, the table parts and texture channels."""
    base = tiny.get_config()
    channels = get_category("table").channels
    return replace(base, name="tiny_table", category="table", texture_vae=replace(base.texture_vae, channels=channels))
