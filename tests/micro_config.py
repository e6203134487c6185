"""The micro run config every training test starts from (a config file: `--config tests/micro_config.py`).

Networks and runs small enough for seconds of CPU on the 32-px procedural table fixture
(`prepared_tables`); tests change what they need with `override` / `--set`.
"""

from pathlib import Path

from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.pixelsnail import PixelSNAILConfig
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.runs.config import RunConfig, StageConfig, load_config, override

PATH = Path(__file__).resolve()

SMALL = dict(channel=8, kernel_size=3, n_block=1, n_res_block=1, res_channel=8, n_head=2, dropout=0.1)


def get_config() -> RunConfig:
    short = StageConfig(batch_size=4, steps=4, log_every=2, checkpoint_every=4)
    return RunConfig(
        name="micro",
        category="table",
        l=32,
        part_vae=PartVAEConfig(channels=(9,), latent=8),
        part_vae_train=short,
        sp_vae=SPVAEConfig(hidden=(32,), latent=4),
        sp_vae_train=short,
        texture_vae=TextureVAEConfig(hidden=(8, 16), res_channels=8, res_blocks=1, n_codes=16, code_dim=8),
        texture_train=short,
        prior_top=PixelSNAILConfig(attention=True, cond_hidden=(16, 8), **SMALL),
        prior_bottom=PixelSNAILConfig(
            attention=False,
            cond_kind="top_map",
            height=16,
            width=8,
            top_height=8,
            top_width=4,
            n_cond_res_block=1,
            cond_res_channel=8,
            **SMALL,
        ),
        prior_top_train=short,
        prior_bottom_train=short,
    )


def micro(*assignments: str) -> RunConfig:
    """The micro RunConfig with `key=value` assignments applied (as `--set` would)."""
    return override(load_config(PATH), list(assignments))


def set_flags(*assignments: str) -> list[str]:
    """The `--set key=value` command-line flags of the assignments."""
    return [a for kv in assignments for a in ("--set", kv)]
