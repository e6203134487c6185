"""Parity with the reference PyTorch networks on identical weights (docs/reference.md).

The fixtures (tests/fixtures/parity/, written by scripts/make_parity_fixtures.py from the reference code
with torch) hold each reference network's state dict and its outputs on seeded inputs. Here the state
dicts are converted without torch and our modules must agree: logits and decodes within 1e-4 of the
reference output's largest magnitude; quantised indices identical except where the reference's two
nearest codes are within that tolerance of each other.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from parity_weights import pixels_to_images, reference_weights

from tmnet_jax.models.convert.geometry import AUTHORS_PART_VAE, AUTHORS_SP_VAE, convert_geovae, convert_spvae
from tmnet_jax.models.convert.pixelsnail import convert_pixelsnail
from tmnet_jax.models.convert.state_dict import ConversionError, read_state_dict
from tmnet_jax.models.convert.vqvae import convert_vqvae
from tmnet_jax.models.pixelsnail import PixelSNAILConfig, param_count, preset_config
from tmnet_jax.models.texture_vae import TextureVAEConfig, texture_vae_preset
from tmnet_jax.sampling.prior import teacher_forced_logits

FIXTURES = Path(__file__).parent / "fixtures" / "parity"
RTOL = 1e-4  # of the reference output's largest magnitude

# Our configs for the fixtures' reference networks (their constructor arguments are in cases.json).
_SMALL = dict(n_codes=16, channel=16, n_block=2, n_res_block=2)
_COND = dict(n_cond_res_block=2, cond_res_channel=8)
PRIORS = {
    "rosinality_pixelsnail_top": preset_config(
        "rosinality-top", height=8, width=8, res_channel=8, n_out_res_block=1, **_SMALL
    ),
    "rosinality_pixelsnail_bottom": preset_config(
        "rosinality-bottom", height=8, width=8, res_channel=16, top_height=4, top_width=4, **_SMALL, **_COND
    ),
    "tmnet_pixelsnail_top_seed": preset_config(
        "tmnet-pytorch-top-seed", height=24, width=8, res_channel=8, cond_codes=16, **_SMALL, **_COND
    ),
    "tmnet_pixelsnail_top_others": preset_config(
        "tmnet-pytorch-top-others",
        **{**_SMALL, **_COND, "n_block": 1, "n_cond_res_block": 1},
        height=24,
        width=8,
        kernel_size=3,
        res_channel=8,
        cond_codes=16,
        cond_dim=96,
    ),
    "tmnet_pixelsnail_bottom": preset_config(
        "tmnet-pytorch-bottom",
        height=16,
        width=8,
        res_channel=16,
        top_height=8,
        top_width=4,
        n_out_res_block=1,
        **_SMALL,
        **_COND,
    ),
}
VQVAES = {
    "rosinality_vqvae": texture_vae_preset(
        "rosinality", channels=3, hidden=(8, 16), top_hidden=(8,), res_channels=8, n_codes=16, code_dim=8
    ),
    "tmnet_vqvae": texture_vae_preset(
        "tmnet-pytorch", hidden=(8, 16, 32), top_hidden=(16,), res_channels=8, n_codes=16, code_dim=8
    ),
}


def _case(name: str):
    cases = json.loads((FIXTURES / "cases.json").read_text())["cases"]
    state = read_state_dict(FIXTURES / f"{name}.weights.npz")
    io = dict(np.load(FIXTURES / f"{name}.io.npz"))
    return cases[name], state, io


def _close(ours, ref, what: str) -> float:
    """Assert |ours - ref| <= RTOL max|ref| and return the largest difference relative to max|ref|."""
    ours, ref = np.asarray(ours, np.float64), np.asarray(ref, np.float64)
    assert ours.shape == ref.shape, (what, ours.shape, ref.shape)
    rel = float(np.abs(ours - ref).max() / np.abs(ref).max())
    assert rel <= RTOL, f"{what}: max |difference| = {rel:.2e} of the largest reference value"
    return rel


def _same_indices(ours, ref, margins, scale: float, what: str) -> None:
    """Indices equal wherever the reference's two nearest codes are further apart than the tolerance."""
    ours, ref = np.asarray(ours), np.asarray(ref)
    decided = margins > RTOL * scale
    assert decided.mean() > 0.9, f"{what}: too many near ties to test"
    assert np.array_equal(ours[decided], ref[decided]), f"{what}: {int((ours != ref)[decided].sum())} indices differ"


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_pixelsnail_logits_match_the_reference(name):
    case, state, io = _case(name)
    model = convert_pixelsnail(state, PRIORS[name], case["source"], name)
    cond = io.get("cond")
    logits = model(jnp.asarray(io["codes"]), None if cond is None else jnp.asarray(cond))
    rel = _close(logits, io["logits"], f"{name} logits")
    print(name, "logits", rel)
    ref = io["logits"]
    top2 = np.sort(ref, axis=-1)[..., -2:]
    decided = (top2[..., 1] - top2[..., 0]) > RTOL * np.abs(ref).max()
    assert np.array_equal(np.argmax(np.asarray(logits), -1)[decided], ref.argmax(-1)[decided])
    if "cond_tokens" in io:
        tokens = model.cond_tokens(jnp.asarray(cond))  # (B, H/2, W/2): the token row tiled
        ours = np.asarray(tokens)[:, :1, : io["cond_tokens"].shape[-1]]
        scale = float(np.abs(model.cond_tokens.embed[...]).max()) ** 2
        _same_indices(ours, io["cond_tokens"], io["cond_token_margins"], scale, f"{name} condition tokens")


@pytest.mark.parametrize("name", sorted(PRIORS))
def test_cached_sampler_conditionals_match_the_reference(name):
    """Teacher forcing through the cached sampler's one-position-at-a-time path: its conditional
    distribution at every position is the reference model's forward logits there."""
    case, state, io = _case(name)
    model = convert_pixelsnail(state, PRIORS[name], case["source"], name)
    cond = io.get("cond")
    logits = teacher_forced_logits(model, jnp.asarray(io["codes"]), None if cond is None else jnp.asarray(cond))
    rel = _close(logits, io["logits"], f"{name} cached-sampler logits")
    print(name, "cached-sampler logits", rel)


@pytest.mark.parametrize("name", sorted(VQVAES))
def test_vqvae_matches_the_reference(name):
    case, state, io = _case(name)
    model = convert_vqvae(state, VQVAES[name], case["source"], name)
    enc = model.encode(jnp.asarray(pixels_to_images(io["pixels"])))
    rel = _close(enc.z_e_top, io["z_e_top"], f"{name} top z_e")
    print(name, "z_e top", rel)
    scale = float(np.abs(io["z_e_top"]).max()) ** 2
    _same_indices(enc.top, io["top"], io["top_margins"], scale, f"{name} top indices")
    # the bottom level sees the top's codes: the fixtures hold no top tie, so the bottom is always checked
    assert np.array_equal(enc.top, io["top"]), f"{name}: top indices differ (a near tie), the bottom cannot be compared"
    rel = _close(enc.z_e_bottom, io["z_e_bottom"], f"{name} bottom z_e")
    print(name, "z_e bottom", rel)
    scale = float(np.abs(io["z_e_bottom"]).max()) ** 2
    _same_indices(enc.bottom, io["bottom"], io["bottom_margins"], scale, f"{name} bottom indices")
    decoded = model.decode_codes(jnp.asarray(io["top"]), jnp.asarray(io["bottom"]))
    rel = _close(decoded, io["decoded_codes"], f"{name} decoded codes")
    print(name, "decode", rel)
    q_t, q_b = model.quant_t.lookup(jnp.asarray(io["top"])), model.quant_b.lookup(jnp.asarray(io["bottom"]))
    _close(model.decode(q_t, q_b), io["decoded"], f"{name} decoded")


def test_a_mismatched_state_dict_names_every_offending_key():
    case, state, _ = _case("rosinality_pixelsnail_top")
    state = dict(state)
    del state["vertical.conv.conv.bias"]
    state["blocks.9.extra"] = np.zeros((3,), np.float32)
    wrong = PRIORS["rosinality_pixelsnail_top"].__class__(
        **{**PRIORS["rosinality_pixelsnail_top"].__dict__, "res_channel": 4}
    )
    with pytest.raises(ConversionError) as err:
        convert_pixelsnail(state, wrong, case["source"], "top.npz")
    msg = str(err.value)
    assert msg.startswith("top.npz: ") and "\n" not in msg
    assert "missing vertical.conv.conv.bias (16,)" in msg
    assert "unexpected blocks.9.extra (3,)" in msg
    assert "blocks.0.resblocks.0.conv1.conv.conv.weight_v: file (8, 16, 5, 5), config (4, 16, 5, 5)" in msg


def test_reference_side_effects_must_be_in_the_config():
    case, state, _ = _case("tmnet_pixelsnail_bottom")
    plain = PixelSNAILConfig(**{**PRIORS["tmnet_pixelsnail_bottom"].__dict__, "torch_inplace_elu": False})
    with pytest.raises(ConversionError, match="torch_inplace_elu must be True"):
        convert_pixelsnail(state, plain, case["source"])
    case, state, _ = _case("tmnet_vqvae")
    plain = TextureVAEConfig(**{**VQVAES["tmnet_vqvae"].__dict__, "torch_inplace_relu": False})
    with pytest.raises(ConversionError, match="torch_inplace_relu must be True"):
        convert_vqvae(state, plain, case["source"])


# The reference networks at our presets' sizes (their state dicts are regenerated from the seed and key list).
PRESET_PRIORS = {
    "preset_rosinality_top": preset_config("rosinality-top"),
    "preset_rosinality_bottom": preset_config("rosinality-bottom"),
    "preset_tmnet_top_seed": preset_config("tmnet-pytorch-top-seed"),
    "preset_tmnet_top_others": preset_config("tmnet-pytorch-top-others"),
    "preset_tmnet_bottom": preset_config("tmnet-pytorch-bottom"),
}
PRESET_VQVAES = {
    "preset_rosinality_vqvae": texture_vae_preset("rosinality"),
    "preset_tmnet_vqvae": texture_vae_preset("tmnet-pytorch"),
}


def preset_case(name: str):
    """(case record, regenerated state dict, stored output summaries) of a preset-size fixture."""
    case = json.loads((FIXTURES / "cases.json").read_text())["cases"][name]
    state = reference_weights([(k, tuple(shape)) for k, shape in case["keys"]], case["weights_seed"])
    moved = FIXTURES / f"{name}.overrides.npz"
    for key, embed in np.load(moved).items() if moved.exists() else ():
        state[key] = embed
        stem = key[: -len("embed")]
        state[stem + "embed_avg"] = embed * state[stem + "cluster_size"][None]
    return case, state, dict(np.load(FIXTURES / f"{name}.io.npz"))


def compare_logit_summaries(logits, io) -> dict[str, float]:
    """Our logits (B, H, W, K) against a preset fixture's summaries; returns the largest differences relative to
    the largest reference magnitude seen (every position: max, logsumexp and argmax; sampled ones: all K)."""
    flat = np.asarray(logits, np.float64).reshape(-1, np.shape(logits)[-1])
    scale = max(np.abs(io["logits_at"]).max(), np.abs(io["logit_max"]).max())
    lse = flat.max(1) + np.log(np.exp(flat - flat.max(1, keepdims=True)).sum(1))
    diffs = {
        "sampled logits": np.abs(flat[io["logit_positions"]] - io["logits_at"]).max() / scale,
        "max": np.abs(flat.max(1) - io["logit_max"].reshape(-1)).max() / scale,
        "logsumexp": np.abs(lse - io["logit_logsumexp"].reshape(-1)).max() / scale,
    }
    for what, rel in diffs.items():
        assert rel <= RTOL, f"{what}: max |difference| = {rel:.2e} of the largest reference value"
    decided = io["logit_margin"].reshape(-1) > RTOL * scale
    assert decided.mean() > 0.9
    assert np.array_equal(flat.argmax(1)[decided], io["logit_argmax"].reshape(-1)[decided])
    return {k: float(v) for k, v in diffs.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESET_PRIORS))
def test_pixelsnail_presets_match_the_reference(name):
    case, state, io = preset_case(name)
    model = convert_pixelsnail(state, PRESET_PRIORS[name], case["source"], name)
    assert param_count(model) == case["parameters"]
    cond = io.get("cond")
    logits = model(jnp.asarray(io["codes"]), None if cond is None else jnp.asarray(cond))
    diffs = compare_logit_summaries(logits, io)
    print(name, diffs)


@pytest.mark.slow
def test_cached_sampler_on_rosinality_top_weights_matches_the_reference():
    """The cached sampler's conditional distribution at every position of a fixed map (teacher forcing) is the
    reference forward pass's, on converted weights at rosinality's full top-prior size."""
    case, state, io = preset_case("preset_rosinality_top")
    model = convert_pixelsnail(state, PRESET_PRIORS["preset_rosinality_top"], case["source"])
    diffs = compare_logit_summaries(teacher_forced_logits(model, jnp.asarray(io["codes"])), io)
    print(diffs)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(PRESET_VQVAES))
def test_vqvae_presets_match_the_reference(name):
    case, state, io = preset_case(name)
    model = convert_vqvae(state, PRESET_VQVAES[name], case["source"], name)
    enc = model.encode(jnp.asarray(pixels_to_images(io["pixels"])))
    q_t, q_b = model.quant_t.lookup(jnp.asarray(io["top"])), model.quant_b.lookup(jnp.asarray(io["bottom"]))
    ours = {
        "z_e_top": enc.z_e_top,
        "z_e_bottom": enc.z_e_bottom,
        "decoded": model.decode(q_t, q_b),
        "decoded_codes": model.decode_codes(jnp.asarray(io["top"]), jnp.asarray(io["bottom"])),
    }
    diffs = {}
    for key, value in ours.items():
        flat = np.asarray(value, np.float64).reshape(-1, np.shape(value)[-1])
        diffs[key] = float(np.abs(flat[io[f"{key}_positions"]] - io[f"{key}_at"]).max() / io[f"{key}_absmax"])
        assert diffs[key] <= RTOL, (key, diffs[key])
    for level in ("top", "bottom"):
        scale = float(np.abs(io[f"z_e_{level}_at"]).max()) ** 2
        _same_indices(getattr(enc, level), io[level], io[f"{level}_margins"], scale, f"{name} {level} indices")
    print(name, diffs)


@pytest.mark.parametrize("name", ["tmnet_geovae", "tmnet_spvae"])
def test_geometry_vaes_match_the_reference(name):
    """The authors' GeoVAE (graph convolutions with self-loop weight 2, ReLU, on our chair template) and SPVAE
    (BatchNorm, sigmoid mean, tanh output), on regenerated weights at their sizes."""
    case, state, io = preset_case(name)
    if name == "tmnet_geovae":
        model = convert_geovae(state, AUTHORS_PART_VAE, "chair", name=name)
        features = pixels_to_images(io["feature_levels"]) * np.float32(0.95)
        mu, logvar = model.encode(jnp.asarray(features))
    else:
        model = convert_spvae(state, AUTHORS_SP_VAE, num_parts=8, part_latent=64, name=name)
        inputs = jnp.asarray(io["inputs"]).reshape(io["inputs"].shape[0], 8, -1)
        mu, logvar = model.encode(inputs[..., :64], inputs[..., 64:])
    diffs = {"mu": _close(mu, io["mu"], f"{name} mu"), "logvar": _close(logvar, io["logvar"], f"{name} logvar")}
    decoded = (
        model.decode(jnp.asarray(io["mu"]))
        if name == "tmnet_geovae"
        else model.decode_standardised(jnp.asarray(io["mu"]))
    )
    diffs["decoded"] = _close(np.asarray(decoded).reshape(io["decoded"].shape), io["decoded"], f"{name} decoded")
    print(name, diffs)


def test_geovae_vertex_order_is_applied():
    """Weights in another vertex order, with that order given, give the same model."""
    case, state, io = preset_case("tmnet_geovae")
    order = np.random.default_rng(0).permutation(2168)  # their vertex i is our vertex order[i]
    theirs = dict(state)
    index = (order[:, None] * 9 + np.arange(9)).reshape(-1)  # their feature slot -> ours
    theirs["geo_encoder.mlp2mu.weight"] = state["geo_encoder.mlp2mu.weight"][:, index]
    theirs["geo_encoder.mlp2var.weight"] = state["geo_encoder.mlp2var.weight"][:, index]
    theirs["geo_decoder.mlp1.weight"] = state["geo_decoder.mlp1.weight"][index]
    a = convert_geovae(state, AUTHORS_PART_VAE, "chair")
    b = convert_geovae(theirs, AUTHORS_PART_VAE, "chair", vertex_order=order)
    np.testing.assert_array_equal(np.asarray(a.to_mu.kernel[...]), np.asarray(b.to_mu.kernel[...]))
    np.testing.assert_array_equal(np.asarray(a.from_latent.kernel[...]), np.asarray(b.from_latent.kernel[...]))
