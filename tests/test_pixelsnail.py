"""PixelSNAIL: causality, cached step == full forward, naive == cached samples, presets, errors."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.errors import ShapeError
from tmnet_jax.models.pixelsnail import PRESETS, PixelSNAILConfig, from_preset, param_count, preset_config
from tmnet_jax.sampling.prior import sample, teacher_forced_logits

# Cached (one position per step) vs full-forward logits, float32 on CPU: observed
# differences are ~1e-7 (summation order only).
LOGIT_ATOL = 1e-5

TINY = {
    "vector": {},
    "none": dict(cond_kind="none"),
    # A bottom-like model: conditioned on a 4 x 2 top map, no attention.
    "top_map": dict(
        cond_kind="top_map", attention=False, top_height=4, top_width=2, cond_res_channel=8, n_cond_res_block=1
    ),
}


@partial(jax.jit, static_argnums=0)
def _forward(graphdef, state, codes, cond):
    return nnx.merge(graphdef, state)(codes, cond)


def forward(model, codes, cond):
    return _forward(*nnx.split(model), codes, cond)


def random_cond(config: PixelSNAILConfig, key, batch: int):
    if config.cond_kind == "vector":
        return jax.random.normal(key, (batch, config.cond_dim))
    if config.cond_kind == "top_map":
        return jax.random.randint(key, (batch, config.top_height, config.top_width), 0, config.n_codes)
    return None


def random_codes(config: PixelSNAILConfig, key, batch: int):
    return jax.random.randint(key, (batch, config.height, config.width), 0, config.n_codes)


@pytest.fixture(scope="module")
def tiny():
    return {kind: from_preset("tiny", seed=3, **kw) for kind, kw in TINY.items()}


@pytest.mark.parametrize("kind", [pytest.param("vector", marks=pytest.mark.slow), "top_map"])
def test_logits_depend_only_on_earlier_positions(tiny, kind):
    model = tiny[kind]
    c = model.config
    n = c.height * c.width
    base = random_codes(c, jax.random.key(0), 1)[0].reshape(-1)
    # Row 0: the base map; row 1 + p: code p changed.
    maps = jnp.stack([base] + [base.at[p].set((base[p] + 1) % c.n_codes) for p in range(n)])
    maps = maps.reshape(n + 1, c.height, c.width)
    cond1 = random_cond(c, jax.random.key(1), 1)
    cond = jnp.broadcast_to(cond1, (n + 1,) + cond1.shape[1:])
    logits = np.asarray(forward(model, maps, cond)).reshape(n + 1, n, c.n_codes)
    change = np.abs(logits[1:] - logits[:1]).max(-1)  # (changed position p, position q)
    earlier_or_same = np.tril(np.ones((n, n), bool))  # q <= p
    assert change[earlier_or_same].max() <= 1e-6
    assert (change[:-1].max(1) > 1e-4).all()  # each code (but the last) affects some later position
    # The condition reaches every position, position 0 included.
    other = forward(model, maps[:1], random_cond(c, jax.random.key(2), 1))
    assert np.abs(np.asarray(other)[0] - logits[0].reshape(c.height, c.width, -1)).max(-1).min() > 1e-4


def _check_teacher_forcing(model, batch=2):
    c = model.config
    codes = random_codes(c, jax.random.key(4), batch)
    cond = random_cond(c, jax.random.key(5), batch)
    full = np.asarray(forward(model, codes, cond))
    cached = np.asarray(teacher_forced_logits(model, codes, cond))
    err = np.abs(full - cached).max()
    print(
        f"{c.height}x{c.width} {c.cond_kind}: max |cached - full| = {err:.2e} (logits up to {np.abs(full).max():.2f})"
    )
    assert err < LOGIT_ATOL


@pytest.mark.parametrize("kind", list(TINY))
@pytest.mark.parametrize("batch", [2, 24])
def test_cached_logits_equal_full_forward_tiny(tiny, kind, batch):
    # batch 24: 24 x 6 padded columns take the rows-above matmul's large-batch layout (cached.SMALL_ROWS)
    _check_teacher_forcing(tiny[kind], batch)


def test_cached_logits_equal_full_forward_deeper_tiny_with_torch_quirk():
    # Two blocks of two residual blocks, an output residual block, PyTorch's in-place ELU.
    model = from_preset(
        "tiny", seed=1, n_block=2, n_res_block=2, n_out_res_block=1, torch_inplace_elu=True, dropout=0.0
    )
    _check_teacher_forcing(model)


@pytest.mark.slow
def test_cached_logits_equal_full_forward_realistic_grids():
    # TM-NET's 96 x 16 top grid (kernel 5, attention, vector condition) and 192 x 32
    # bottom grid (conditioned on a 96 x 16 top map), narrow so that the test is fast.
    top = from_preset("tmnet-top", channel=32, res_channel=32, n_block=1, n_res_block=1, n_head=2)
    _check_teacher_forcing(top, batch=1)
    bottom = from_preset(
        "tmnet-bottom", channel=16, res_channel=16, n_block=1, n_res_block=1, cond_res_channel=16, n_cond_res_block=1
    )
    _check_teacher_forcing(bottom, batch=1)


@pytest.mark.slow
def test_row_precompute_path_kernel5_several_blocks():
    # rosinality's top prior shape (kernel 5: k - 1 = 4 rows above, unconditioned, attention)
    # on an 8 x 8 grid with narrow layers: the per-row rows-above matmuls, the skipped rows
    # above the map (rows 0..3), several residual blocks per PixelBlock, and the rows shifted
    # into the rows-above buffers at every row end; teacher forcing and naive == cached.
    model = from_preset(
        "rosinality-top", height=8, width=8, n_codes=16, channel=16, res_channel=8, n_block=2, n_res_block=2, n_head=2
    )
    _check_teacher_forcing(model, batch=2)
    key = jax.random.key(11)
    naive = sample(model, None, key, method="naive", temperature=0.5, batch=2)
    cached = sample(model, None, key, method="cached", temperature=0.5, batch=2)
    np.testing.assert_array_equal(np.asarray(naive), np.asarray(cached))


@pytest.mark.parametrize("kind", list(TINY))
def test_naive_and_cached_samples_are_identical(tiny, kind):
    model = tiny[kind]
    c = model.config
    cond = random_cond(c, jax.random.key(6), 2)
    key = jax.random.key(7)
    # A lower temperature makes the (small, freshly initialised) logits matter against the noise.
    naive = sample(model, cond, key, method="naive", temperature=0.5, batch=2)
    cached = sample(model, cond, key, method="cached", temperature=0.5, batch=2)
    assert naive.shape == (2, c.height, c.width) and naive.dtype == jnp.int32
    assert 0 <= int(naive.min()) and int(naive.max()) < c.n_codes
    np.testing.assert_array_equal(np.asarray(naive), np.asarray(cached))
    assert not np.array_equal(naive[0], naive[1])
    assert not np.array_equal(cached, sample(model, cond, jax.random.key(8), temperature=0.5, batch=2))


def test_presets_build_and_parameter_counts():
    counts = {}
    for name in PRESETS:
        model = from_preset(name) if name == "tiny" else nnx.eval_shape(lambda name=name: from_preset(name))
        c = model.config
        counts[name] = param_count(model)
        codes = jax.ShapeDtypeStruct((1, c.height, c.width), jnp.int32)
        cond = {
            "none": None,
            "vector": jax.ShapeDtypeStruct((1, c.cond_dim), jnp.float32),
            "quantized_vector": jax.ShapeDtypeStruct((1, c.cond_dim), jnp.float32),
            "top_map": jax.ShapeDtypeStruct((1, c.top_height, c.top_width), jnp.int32),
        }[c.cond_kind]
        graphdef = nnx.graphdef(model)
        out = jax.eval_shape(lambda s, x, y, g=graphdef: nnx.merge(g, s)(x, y), nnx.state(model), codes, cond)
        assert out.shape == (1, c.height, c.width, c.n_codes)
    print("parameter counts:", {k: f"{v / 1e6:.2f} M" for k, v in counts.items()})
    assert 80e6 < counts["rosinality-top"] < 90e6  # docs/models.md#pixelsnail-priors: about 85 M
    assert counts["tiny"] < 50_000
    assert PRESETS["tmnet-top"] == PixelSNAILConfig()
    assert preset_config("tmnet-bottom").height == 192 and not preset_config("tmnet-bottom").attention
    assert preset_config("tiny", channel=8, n_head=4).channel == 8


def test_preset_and_config_errors():
    with pytest.raises(ValueError, match="unknown PixelSNAIL preset 'huge'"):
        from_preset("huge")
    with pytest.raises(ValueError, match="unknown PixelSNAILConfig field"):
        from_preset("tiny", channels=8)
    with pytest.raises(ValueError, match="odd"):
        preset_config("tiny", kernel_size=4)
    with pytest.raises(ValueError, match="half the grid"):
        preset_config("tiny", cond_kind="top_map", top_height=3, top_width=2, cond_res_channel=8)


def test_low_temperature_gives_the_argmax(tiny):
    model = tiny["vector"]
    cond = random_cond(model.config, jax.random.key(9), 1)[0]  # one vector, shared by the batch
    codes = sample(model, cond, jax.random.key(10), temperature=1e-5, batch=2)
    logits = forward(model, codes, jnp.broadcast_to(cond, (2,) + cond.shape))
    np.testing.assert_array_equal(np.asarray(jnp.argmax(logits, -1)), np.asarray(codes))


def test_clear_errors(tiny):
    vec, none, top = tiny["vector"], tiny["none"], tiny["top_map"]
    key = jax.random.key(0)
    codes = random_codes(vec.config, key, 1)
    with pytest.raises(ValueError, match="unknown sampling method 'beam'"):
        sample(vec, jnp.zeros(8), key, method="beam")
    with pytest.raises(ValueError, match="needs a condition vector of size 8"):
        sample(vec, None, key)
    with pytest.raises(ValueError, match="needs a condition vector"):
        vec(codes)
    with pytest.raises(ValueError, match=r"cond must have shape \(1, 8\)"):
        vec(codes, jnp.zeros((1, 5)))
    with pytest.raises(ValueError, match="needs a 4x2 top index map"):
        sample(top, None, key)
    with pytest.raises(ValueError, match="integer"):
        sample(top, jnp.zeros((4, 2)), key)
    with pytest.raises(ValueError, match="unconditioned"):
        sample(none, jnp.zeros(8), key)
    with pytest.raises(ValueError, match="3 samples but batch=2"):
        sample(vec, jnp.zeros((3, 8)), key, batch=2)
    with pytest.raises(ValueError, match="temperature"):
        sample(vec, jnp.zeros(8), key, temperature=0.0)
    with pytest.raises(ValueError, match=r"codes must have shape \(B, 8, 4\)"):
        vec(codes[:, :4], jnp.zeros((1, 8)))


def test_classifier_free_guidance_draws_from_the_mixed_logits(tiny):
    model = tiny["vector"]
    c = model.config
    cond, uncond = random_cond(c, jax.random.key(11), 2), random_cond(c, jax.random.key(12), 2)
    key, scale, temperature = jax.random.key(13), 2.5, 0.5
    codes = sample(model, cond, key, temperature=temperature, batch=2, uncond=uncond, guidance=scale)
    # the full network on the drawn map gives every position's logits (they see earlier positions only)
    guided, plain = forward(model, codes, cond), forward(model, codes, uncond)
    mixed = (guided + scale * (guided - plain)).reshape(2, c.height * c.width, c.n_codes)
    # row b, position p: the noise of fold_in(fold_in(key, b), p)
    expected = jnp.array(
        [
            [
                jax.random.categorical(jax.random.fold_in(jax.random.fold_in(key, b), p), mixed[b, p] / temperature)
                for p in range(mixed.shape[1])
            ]
            for b in range(2)
        ]
    )
    np.testing.assert_array_equal(np.asarray(expected).reshape(codes.shape), np.asarray(codes))
    # scale 0 draws the plain conditional sample; a stronger scale changes the maps
    np.testing.assert_array_equal(
        np.asarray(sample(model, cond, key, temperature=temperature, batch=2, uncond=uncond, guidance=0.0)),
        np.asarray(sample(model, cond, key, temperature=temperature, batch=2)),
    )
    assert not np.array_equal(np.asarray(codes), np.asarray(sample(model, cond, key, temperature=temperature, batch=2)))
    with pytest.raises(ValueError, match="needs the cached sampler"):
        sample(model, cond, key, method="naive", batch=2, uncond=uncond, guidance=1.0)
    with pytest.raises(ValueError, match="guidance must be >= 0"):
        sample(model, cond, key, batch=2, uncond=uncond, guidance=-1.0)


@pytest.mark.parametrize("kind", list(TINY))
def test_bfloat16_compute_agrees_with_float32(kind, capsys):
    # The same float32 parameters (same seed), computed in bfloat16: teacher-forced logits of a fixed
    # code map keep their argmax at >= 99 % of positions (whole-map forward and the cached step), and
    # the logits stay float32. Sampled maps may part after the first differing draw.
    f32 = from_preset("tiny", seed=3, **TINY[kind])
    bf16 = from_preset("tiny", seed=3, dtype="bfloat16", **TINY[kind])
    c = f32.config
    codes = random_codes(c, jax.random.key(5), 8)
    cond = random_cond(c, jax.random.key(6), 8)
    want = forward(f32, codes, cond)
    for got in (forward(bf16, codes, cond), teacher_forced_logits(bf16, codes, cond)):
        assert got.dtype == jnp.float32
        agree = float(jnp.mean(jnp.argmax(got, -1) == jnp.argmax(want, -1)))
        worst = float(jnp.max(jnp.abs(got - want)))
        with capsys.disabled():
            print(f"\n{kind}: bfloat16 argmax agreement {agree:.4f}, largest logit difference {worst:.4f}")
        assert agree >= 0.99
        assert 0.0 < worst < 0.1  # bfloat16 rounds (not 0) but stays close
    maps = sample(bf16, cond, jax.random.key(7), batch=8)
    assert maps.shape == (8, c.height, c.width) and maps.dtype == jnp.int32


def test_dtype_errors_and_parameter_dtype():
    with pytest.raises(ValueError, match="dtype must be one of"):
        PixelSNAILConfig(dtype="float64")
    model = from_preset("tiny", param_dtype="bfloat16")
    assert {x.dtype for x in jax.tree.leaves(nnx.state(model, nnx.Param))} == {jnp.dtype(jnp.bfloat16)}


@pytest.mark.parametrize("kind", ["vector", "top_map"])
def test_first_rows_logits_are_the_full_maps_first_rows(tiny, kind):
    # what the reference sampler runs at every position: the network on the rows so far
    model = tiny[kind]
    c = model.config
    codes, cond = random_codes(c, jax.random.key(8), 2), random_cond(c, jax.random.key(9), 2)
    full = forward(model, codes, cond)
    for rows in (1, 3, c.height):
        np.testing.assert_allclose(model.first_rows_logits(codes[:, :rows], cond), full[:, :rows], atol=LOGIT_ATOL)


def test_a_map_depends_only_on_its_row_key(tiny):
    # maps drawn one at a time equal the same maps drawn in one batch with their keys, in any order
    model = tiny["vector"]
    c = model.config
    cond = random_cond(c, jax.random.key(12), 3)
    keys = jax.random.split(jax.random.key(13), 3)
    batched = sample(model, cond, keys, batch=3)
    for b in range(3):
        alone = sample(model, cond[b : b + 1], keys[b : b + 1], batch=1)
        np.testing.assert_array_equal(np.asarray(alone[0]), np.asarray(batched[b]))
    order = jnp.array([2, 0, 1])
    np.testing.assert_array_equal(np.asarray(sample(model, cond[order], keys[order], batch=3)), batched[order])
    # one key: row b draws with fold_in(key, b)
    one = sample(model, cond, keys[0], batch=3)
    rows = jax.vmap(lambda b: jax.random.fold_in(keys[0], b))(jnp.arange(3))
    np.testing.assert_array_equal(np.asarray(one), np.asarray(sample(model, cond, rows, batch=3)))
    with pytest.raises(ShapeError, match="one key or one per row"):
        sample(model, cond, keys[:2], batch=3)
