"""`draw_phase`: one program for a phase's levels and decode draws what the samplers and decoders draw one
call at a time, fused or split, with one decoder or several, plain or image-guided."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.data.image_condition import COLOUR_STATISTICS
from tmnet_jax.errors import ShapeError
from tmnet_jax.models.image_prior import ImageEncoder, ImagePrior
from tmnet_jax.models.pixelsnail import PixelSNAIL, preset_config
from tmnet_jax.models.texture_vae import TextureVAE, TextureVAEConfig
from tmnet_jax.models.texture_vaes import TextureVAEs
from tmnet_jax.sampling.draws import row_key
from tmnet_jax.sampling.phase import draw_phase
from tmnet_jax.sampling.prior import sample

VAE = TextureVAEConfig(hidden=(8, 16), res_channels=8, res_blocks=1, n_codes=16, code_dim=8)
COND = 4
FEATURES = 3


@pytest.fixture(scope="module")
def models():
    top = PixelSNAIL(preset_config("tiny", height=24, width=4, cond_dim=COND, dropout=0.0), nnx.Rngs(1))
    bottom_config = preset_config(
        "tiny",
        height=48,
        width=8,
        cond_kind="top_map",
        top_height=24,
        top_width=4,
        n_cond_res_block=1,
        cond_res_channel=8,
        attention=False,
        dropout=0.0,
    )
    bottom = PixelSNAIL(bottom_config, nnx.Rngs(2))
    guided_top = ImagePrior(
        PixelSNAIL(
            preset_config("tiny", height=24, width=4, cond_dim=COND + FEATURES + COLOUR_STATISTICS, dropout=0.0),
            nnx.Rngs(3),
        ),
        ImageEncoder((4,), FEATURES, nnx.Rngs(4)),
    )
    vaes = TextureVAEs({"a": TextureVAE(VAE, nnx.Rngs(5)), "b": TextureVAE(VAE, nnx.Rngs(6))}, ("a", "b"), "a")
    return top, bottom, guided_top, vaes


def one_call_at_a_time(priors, vaes, parts, cond, groups, images=None, blank=None, guidance=0.0):
    maps, above = [], cond
    for n, prior in enumerate(priors):
        keys = jnp.stack([row_key(jax.random.fold_in(k, n), r, rows) for k, rows in groups for r in range(rows)])
        uncond = None
        if isinstance(prior, ImagePrior):
            uncond = prior.condition(above, blank) if guidance > 0 else None
            above, prior = prior.condition(above, images), prior.prior
        above = np.asarray(sample(prior, above, keys, batch=len(cond), uncond=uncond, guidance=guidance))
        maps.append(above)
    return tuple(maps), vaes.decode(tuple(maps), parts)


def groups_of(sizes, seed=0):
    return [(jax.random.fold_in(jax.random.key(seed), g), n) for g, n in enumerate(sizes)]


@pytest.mark.parametrize("parts", [[0, 0, 0, 0], [1, 0, 1, 0]], ids=["one decoder", "two decoders"])
def test_fused_and_split_phases_draw_what_single_calls_draw(models, parts):
    top, bottom, _, vaes = models
    cond = np.random.default_rng(0).normal(size=(4, COND)).astype(np.float32)
    groups = groups_of([1, 3])
    expected_maps, expected_patches = one_call_at_a_time([top, bottom], vaes, parts, cond, groups)
    timings = {}
    for timed in (None, timings):
        maps, patches = draw_phase(
            [top, bottom], vaes.decoders(parts), cond, groups, 1.0, timings=timed, names=("level_0", "level_1")
        )
        for got, want in zip(maps, expected_maps):
            np.testing.assert_array_equal(got, want)
        np.testing.assert_allclose(patches, expected_patches, atol=1e-5)
        assert patches.shape == (4, 6, 32, 32, 4) and np.abs(patches).max() <= 1.0
    assert set(timings) == {"decode_s"} | {f"level_{n}" for n in range(2)}


def test_image_guided_phase_with_guidance(models):
    _, bottom, guided_top, vaes = models
    rng = np.random.default_rng(1)
    cond = rng.normal(size=(3, COND)).astype(np.float32)
    images = rng.uniform(-1, 1, size=(3, 16, 16, 4)).astype(np.float32)
    blank = np.zeros_like(images)
    groups, parts = groups_of([2, 1], seed=5), [0, 1, 1]
    for guidance in (0.0, 2.0):
        want = one_call_at_a_time([guided_top, bottom], vaes, parts, cond, groups, images, blank, guidance)
        got = draw_phase([guided_top, bottom], vaes.decoders(parts), cond, groups, 1.0, images, blank, guidance)
        for a, b in zip(got[0], want[0]):
            np.testing.assert_array_equal(a, b)
        np.testing.assert_allclose(got[1], want[1], atol=1e-5)
    first, second = (
        draw_phase([guided_top, bottom], vaes.decoders(parts), cond, groups, 1.0, images, blank, g)[0][0]
        for g in (0.0, 4.0)
    )
    assert (first != second).any()  # the guidance changes the draws


def test_bad_phase_inputs(models):
    top, bottom, guided_top, vaes = models
    cond = np.zeros((2, COND), np.float32)
    with pytest.raises(ShapeError, match="rows"):
        draw_phase([top, bottom], vaes.decoders([0, 0, 0]), cond, groups_of([2]), 1.0)
    with pytest.raises(ShapeError, match="blank"):
        draw_phase(
            [guided_top, bottom], vaes.decoders([0, 0]), cond, groups_of([2]), 1.0, np.zeros((2, 16, 16, 4)), None, 1.0
        )
