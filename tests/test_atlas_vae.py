"""The whole-atlas TextureVAE (texture_vae.layout = "atlas", Fig 18): atlas assembly, three levels, the part API."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from micro_config import micro

from tmnet_jax.geometry.box import atlas_to_patches, patches_to_atlas
from tmnet_jax.models.atlas_vae import AtlasTextureVAE, make_texture_vae, to_atlas, to_patches
from tmnet_jax.models.texture_features import seed_features
from tmnet_jax.models.texture_vae import TextureVAE, TextureVAEConfig, part_texture_features, texture_features

TINY = TextureVAEConfig(hidden=(8, 16), res_channels=8, res_blocks=1, n_codes=32, code_dim=8)
ATLAS = replace(TINY, layout="atlas")


def _patches(key, b=2, l=32):
    return jax.random.uniform(key, (b, 6, l, l, 4), minval=-1.0, maxval=1.0)


def test_atlas_assembly_matches_the_numpy_layout():
    x = np.asarray(_patches(jax.random.key(0), l=8))
    np.testing.assert_array_equal(np.asarray(to_atlas(jnp.asarray(x))), patches_to_atlas(x, fill=-1.0))
    atlas = patches_to_atlas(x)
    np.testing.assert_array_equal(np.asarray(to_patches(jnp.asarray(atlas))), atlas_to_patches(atlas))
    np.testing.assert_array_equal(np.asarray(to_patches(jnp.asarray(atlas))), x)


def test_three_levels_over_the_whole_atlas():
    model = make_texture_vae(ATLAS, nnx.Rngs(0))
    assert isinstance(model, AtlasTextureVAE) and isinstance(make_texture_vae(TINY, nnx.Rngs(0)), TextureVAE)
    assert ATLAS.levels == ("top", "middle", "bottom") and TINY.levels == ("top", "bottom")
    # l = 32: bottom 8 x 8 per patch side, middle 4, top 2; stored as the atlas's (3 h, 4 h)
    assert ATLAS.map_shapes(32) == {"top": (6, 8), "middle": (12, 16), "bottom": (24, 32)}
    assert TINY.map_shapes(32) == {"top": (24, 4), "bottom": (48, 8)}
    x = _patches(jax.random.key(1))
    recon, commitment, stats = model(x)
    assert recon.shape == x.shape and commitment.shape == () and len(stats) == 3
    assert [float(s.counts.sum()) for s in stats] == [2 * 6 * 8, 2 * 12 * 16, 2 * 24 * 32]
    codes = model.encode_parts(x)
    assert [m.shape for m in codes.maps] == [(2, 6, 8), (2, 12, 16), (2, 24, 32)]
    assert [z.shape for z in codes.z_e] == [(2, 6, 8, 8), (2, 12, 16, 8), (2, 24, 32, 8)]
    # decoding the index maps is the forward pass's reconstruction (both use the quantised codes)
    np.testing.assert_allclose(model.decode_parts(codes.maps), recon, atol=1e-5)
    np.testing.assert_allclose(model.decode_parts(codes.z_e, quantise=True), recon, atol=1e-5)
    # a patch's decoded texels depend on its neighbours in the atlas (one image, not six)
    moved = x.at[:, 1].set(-x[:, 1])
    assert not np.allclose(model(moved)[0][:, 0], recon[:, 0], atol=1e-4)
    features = part_texture_features(model, codes)
    assert features.shape == (2, 6 * 2 * 8)
    np.testing.assert_allclose(seed_features(model, x), features, rtol=1e-5, atol=1e-6)


def test_patch_layout_part_api_is_the_per_patch_encoding():
    model = TextureVAE(TINY, nnx.Rngs(0))
    x = _patches(jax.random.key(2))
    codes = model.encode_parts(x)
    flat = model.encode(x.reshape(-1, 32, 32, 4))
    np.testing.assert_array_equal(codes.maps[0], flat.top.reshape(2, 6 * 4, 4))
    np.testing.assert_array_equal(codes.maps[1], flat.bottom.reshape(2, 6 * 8, 8))
    np.testing.assert_allclose(part_texture_features(model, codes), texture_features(flat), rtol=1e-6)
    np.testing.assert_allclose(
        model.decode_parts(codes.maps), model.decode_codes(flat.top, flat.bottom).reshape(x.shape), atol=1e-6
    )


@pytest.mark.slow
def test_atlas_layout_trains_three_level_maps_and_a_prior_chain(prepared_tables, tmp_path):
    """texture_vae.layout=atlas: the TextureVAE stage trains the whole-atlas model, `tmnet encode` writes three
    maps per part in the atlas's shape, each key gets a top, middle and bottom prior (the middle conditioned on
    the top map, the bottom on the middle map), and a shape is sampled through the chain."""
    from tmnet_jax.pipeline.stages import StageContext, prior_specs, run_stages
    from tmnet_jax.runs.metrics import read_metrics
    from tmnet_jax.runs.restore import load_prior, load_texture_vae, load_texture_vaes
    from tmnet_jax.sampling.textures import TextureModel, geometry_vectors
    from tmnet_jax.train.encode import encode_dataset
    from tmnet_jax.train.texture_vae import train_texture_vae

    config = micro(
        "texture_vae.layout=atlas",
        "texture_train.steps=2",
        "texture_train.log_every=1",
        "prior_geometry=descriptor",
        *(f"{s}.{k}=1" for s in ("prior_top_train", "prior_bottom_train") for k in ("steps", "checkpoint_every")),
    )
    run = tmp_path / "run"
    train_texture_vae(config, prepared_tables, run, progress=False)
    assert isinstance(load_texture_vae(run)[0], AtlasTextureVAE)
    records = read_metrics(run / "texture_vae" / "metrics.jsonl")
    assert {"perplexity_top", "perplexity_middle", "perplexity_bottom"} <= set(records[-1])
    index = encode_dataset(run, prepared_tables, progress=False)
    assert index["levels"] == ["top", "middle", "bottom"] and not index["failed"]
    assert (index["top_shape"], index["middle_shape"], index["bottom_shape"]) == ([6, 8], [12, 16], [24, 32])
    name = prepared_tables.split("train")[0]
    with np.load(run / "encoded" / f"{name}.npz") as data:
        assert data["middle"].shape == (len(data["parts"]), 12, 16) and data["bottom"].shape[1:] == (24, 32)

    specs = prior_specs(config)[:3]
    assert [s.name for s in specs] == ["pixelsnail_top_seed", "pixelsnail_middle_seed", "pixelsnail_bottom_seed"]
    run_stages(specs, StageContext(config, prepared_tables, run, progress=False), evaluate=False)
    middle, bottom = load_prior(run, "middle", "seed")[0].config, load_prior(run, "bottom", "seed")[0].config
    assert (middle.height, middle.width, middle.top_height, middle.top_width) == (12, 16, 6, 8)
    assert (bottom.height, bottom.width, bottom.top_height, bottom.top_width) == (24, 32, 12, 16)

    levels = ("top", "middle", "bottom")
    priors = {(level, "seed"): load_prior(run, level, "seed")[0] for level in levels}
    textures = TextureModel(load_texture_vaes(run)[0], priors, load_prior(run, "top", "seed")[1], "texture_vae")
    g = prepared_tables.geometry(name)
    features = prepared_tables.normalizer.normalize(g["features"]).astype(np.float32)
    vectors = geometry_vectors("descriptor", g["exists"].astype(bool), None, features, g["structure"])
    seed = textures.plan.seed
    drawn = textures.sample_shape({seed: vectors[seed]}, jax.random.key(0))
    assert drawn[seed]["middle"].shape == (12, 16) and drawn[seed]["patches"].shape == (6, 32, 32, 4)
    again = textures.decode(tuple(drawn[seed][lv][None] for lv in textures.levels), [seed])[0]
    np.testing.assert_allclose(drawn[seed]["patches"], again, atol=1e-6)
