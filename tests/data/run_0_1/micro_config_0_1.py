from tmnet_jax.models.part_vae import PartVAEConfig
from tmnet_jax.models.pixelsnail import PixelSNAILConfig
from tmnet_jax.models.sp_vae import SPVAEConfig
from tmnet_jax.models.texture_vae import TextureVAEConfig
from tmnet_jax.train.config import RunConfig, StageConfig

SMALL = dict(channel=8, kernel_size=3, n_block=1, n_res_block=1, res_channel=8, n_head=2, dropout=0.1)

def get_config():
    short = StageConfig(batch_size=4, steps=4, log_every=2, checkpoint_every=4, keep_checkpoints=1)
    return RunConfig(name="micro", category="table", l=32,
        part_vae=PartVAEConfig(channels=(9,), latent=8), part_vae_train=short,
        sp_vae=SPVAEConfig(hidden=(32,), latent=4), sp_vae_train=short,
        texture_vae=TextureVAEConfig(hidden=(8, 16), res_channels=8, res_blocks=1, n_codes=16, code_dim=8),
        texture_train=short,
        prior_top=PixelSNAILConfig(attention=True, cond_hidden=(16, 8), **SMALL),
        prior_bottom=PixelSNAILConfig(attention=False, cond_kind="top_map", height=16, width=8, top_height=8, top_width=4,
                                      n_cond_res_block=1, cond_res_channel=8, **SMALL),
        prior_top_train=short, prior_bottom_train=short)
