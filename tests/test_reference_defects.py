"""Where tmnet-jax differs from the reference code on purpose (docs/reference.md#known-defects-of-the-authors-code).

Each test shows one defect of the authors' code (or its Jittor port) and our behaviour, and where a user needs
the reference behaviour to run the authors' weights, the config switch that gives it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from tmnet_jax.data.conditions import prior_condition
from tmnet_jax.models.pixelsnail import from_preset
from tmnet_jax.models.texture_vae import TextureVAEConfig, texture_losses


def test_condition_order_is_one_order_and_the_authors_training_order_is_a_switch():
    """The authors build [vgg, geometry] in training and [geometry, vgg] at sampling, so their priors are sampled
    on a condition they never saw. We build one order for both; "texture_first" is their training order."""
    geometry, texture = np.arange(3.0), np.arange(10.0, 15.0)
    ours = prior_condition(geometry, texture)
    assert ours.tolist() == [0, 1, 2, 10, 11, 12, 13, 14]
    assert prior_condition(geometry, texture, "texture_first").tolist() == [10, 11, 12, 13, 14, 0, 1, 2]
    assert prior_condition(geometry, None, "texture_first").tolist() == [0, 1, 2]  # the seed part: geometry alone


def test_the_seam_loss_is_applied():
    """The authors compute the 12 seam terms and never add them to the loss. Ours is in the total with
    `texture_vae.seam_weight` (1.0); seam_weight 0 is the reference's loss."""
    rng = np.random.default_rng(0)
    recon = jnp.asarray(rng.uniform(-1, 1, (2, 6, 8, 8, 4)), jnp.float32)
    target = jnp.asarray(rng.uniform(-1, 1, (2, 6, 8, 8, 4)), jnp.float32)
    ours = texture_losses(recon, target, jnp.zeros(()), TextureVAEConfig())
    reference = texture_losses(recon, target, jnp.zeros(()), TextureVAEConfig(seam_weight=0.0))
    assert float(ours["seam"]) > 0.1
    np.testing.assert_allclose(float(ours["loss"]) - float(reference["loss"]), float(ours["seam"]), rtol=1e-5)
    np.testing.assert_allclose(float(reference["loss"]), float(reference["l1"]), rtol=1e-6)


def _leaks(model) -> int:
    """How many (changed code p, logit position q <= p) pairs see the change: 0 for a causal model."""
    c = model.config
    n = c.height * c.width
    base = jax.random.randint(jax.random.key(0), (n,), 0, c.n_codes)
    maps = jnp.stack([base] + [base.at[p].set((base[p] + 1) % c.n_codes) for p in range(n)])
    cond = jnp.broadcast_to(jax.random.normal(jax.random.key(1), (1, c.cond_dim)), (n + 1, c.cond_dim))
    logits = np.asarray(model(maps.reshape(n + 1, c.height, c.width), cond)).reshape(n + 1, n, -1)
    change = np.abs(logits[1:] - logits[:1]).max(-1)
    return int((change[np.tril(np.ones((n, n), bool))] > 1e-6).sum())


def test_the_jittor_ports_pixel_leak_is_not_ours():
    """The Jittor port of the authors' code comments out the zeroing of the causal kernels' last row from the
    centre on (and builds its attention mask with the wrong shape): the logits at a position then see the code
    there and to its right, so training looks good and sampling fails. Ours keep the mask in the kernel itself."""
    model = from_preset("tiny", seed=5, attention=False, dropout=0.0)
    assert _leaks(model) == 0
    keys = iter(jax.random.split(jax.random.key(2), 64))
    for block in model.blocks:  # the Jittor port: no masking, so the masked kernel entries train like the others
        for res in block.res:
            for conv in (res.conv1, res.conv2):
                conv.causal = 0
                conv.v[...] = conv.v[...] + 0.1 * jax.random.normal(next(keys), conv.v.shape)
    assert _leaks(model) > 0


def test_seed_texture_features_premultiply_alpha_in_training_and_sampling_alike():
    """The authors premultiply RGB by alpha when they extract seed-texture features for sampling but not for
    training. Ours premultiply in the one extractor both use: the colour under transparent texels (the baked
    atlases' fill) does not change the feature."""
    from tmnet_jax.models.texture_features import premultiplied_rgb

    rng = np.random.default_rng(1)
    patches = rng.uniform(-1, 1, (1, 6, 8, 8, 4)).astype(np.float32)
    refilled = patches.copy()
    holes = patches[..., 3] <= 0
    refilled[..., :3][holes] = rng.uniform(-1, 1, (int(holes.sum()), 3))
    assert holes.any() and not np.array_equal(patches, refilled)
    np.testing.assert_array_equal(np.asarray(premultiplied_rgb(patches)), np.asarray(premultiplied_rgb(refilled)))
