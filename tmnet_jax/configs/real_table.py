"""Real tables, tens of them (the Sweet Home 3D tables at l = 64): `real_chair`'s network sizes, KL weights
and early stopping with the table category's parts.

Two of real_chair's settings were chosen on chairs and are not taken over until measured on tables: the
PartVAEs' weight decay (tables keep tiny's Adam) and the SP-VAE's latent 32 (tables keep 16).
Prepare the data with augmentation as for chairs, e.g.
`tmnet data prepare RAW --category table --l 64 --test-fraction 0.15 --mirror --scale 0.92,1,1.08`.
"""

from dataclasses import replace

from tmnet_jax.configs import real_chair, tiny
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.runs.config import RunConfig


def get_config() -> RunConfig:
    base = real_chair.get_config()
    channels = get_category("table").channels
    return replace(
        base,
        name="real_table",
        category="table",
        part_vae_optimizer=tiny.get_config().part_vae_optimizer,
        sp_vae=replace(base.sp_vae, latent=16),
        texture_vae=replace(base.texture_vae, channels=channels),
    )
