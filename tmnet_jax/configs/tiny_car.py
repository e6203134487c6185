"""Tiny run for procedural cars: the tiny chair config (tmnet_jax/configs/tiny.py) with the car category."""

from dataclasses import replace

from tmnet_jax.configs import tiny
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.runs.config import RunConfig


def get_config() -> RunConfig:
    """The tiny config for cars: the same sizes and steps as tiny, the car parts and texture channels.

    Cars have RGB textures (no holes): the TextureVAE reads and writes three channels."""
    base = tiny.get_config()
    channels = get_category("car").channels
    return replace(base, name="tiny_car", category="car", texture_vae=replace(base.texture_vae, channels=channels))
