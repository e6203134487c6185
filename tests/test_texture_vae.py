"""TextureVAE: shapes, EMA closed form, seam loss, straight-through gradients, dead codes, pure boundary."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from flax import nnx

from tmnet_jax.geometry.box import seam_consistency
from tmnet_jax.models.texture_vae import (
    Codebook,
    TextureVAE,
    TextureVAEConfig,
    apply_codebook_updates,
    ema_update,
    hole_loss,
    perplexity,
    pick_candidates,
    reseed_dead_codes,
    seam_loss,
    texture_losses,
)

TINY = TextureVAEConfig(hidden=(8, 16, 32), res_channels=8, n_codes=32, code_dim=16)


def _patches(key, b=2, l=32):
    return jax.random.uniform(key, (b, 6, l, l, 4), minval=-1.0, maxval=1.0)


@pytest.mark.slow
def test_shapes_and_index_ranges():
    model = TextureVAE(TINY, nnx.Rngs(0))
    x = _patches(jax.random.key(1))
    recon, commitment, (top, bottom) = model(x)
    assert recon.shape == x.shape and commitment.shape == ()
    assert top.counts.shape == (32,) and bottom.sums.shape == (32, 16)
    assert float(top.counts.sum()) == 12 * 2 * 2 and float(bottom.counts.sum()) == 12 * 4 * 4
    enc = model.encode(x.reshape(-1, 32, 32, 4))
    assert enc.top.shape == (12, 2, 2) and enc.bottom.shape == (12, 4, 4)
    assert enc.z_e_top.shape == (12, 2, 2, 16) and enc.z_e_bottom.shape == (12, 4, 4, 16)
    assert 0 <= int(enc.top.min()) and int(enc.bottom.max()) < 32
    assert model.decode_codes(enc.top, enc.bottom).shape == (12, 32, 32, 4)
    assert TextureVAEConfig().grid(256) == (32, 16)  # the authors' sizes


def test_ema_update_matches_the_closed_form():
    decay, eps = 0.9, 1e-5
    n0 = np.array([2.0, 0.5, 1.0])
    m0 = np.array([[1.0, 0.0], [0.0, 2.0], [1.0, 1.0]])
    z = np.array([[1.0, 1.0], [3.0, 1.0], [0.0, 4.0]])
    idx = np.array([0, 0, 1])  # two vectors to code 0, one to code 1, none to code 2
    counts = np.bincount(idx, minlength=3).astype(float)
    sums = np.zeros((3, 2))
    np.add.at(sums, idx, z)
    n, m, e = ema_update(jnp.array(n0), jnp.array(m0), jnp.array(counts), jnp.array(sums), decay, eps)
    n_want = decay * n0 + (1 - decay) * counts  # [2.0, 0.55, 0.9]
    m_want = decay * m0 + (1 - decay) * sums
    smoothed = (n_want + eps) / (n_want.sum() + 3 * eps) * n_want.sum()
    np.testing.assert_allclose(n, n_want, rtol=1e-6)
    np.testing.assert_allclose(m, m_want, rtol=1e-6)
    np.testing.assert_allclose(e, m_want / smoothed[:, None], rtol=1e-5)
    np.testing.assert_allclose(n, [2.0, 0.55, 0.9], rtol=1e-6)


def test_forward_statistics_are_what_ema_needs():
    model = TextureVAE(TINY, nnx.Rngs(0))
    _, _, (top, _) = model(_patches(jax.random.key(2)))
    enc = model.encode(_patches(jax.random.key(2)).reshape(-1, 32, 32, 4))
    z = enc.z_e_top.reshape(-1, 16)
    idx = enc.top.reshape(-1)
    np.testing.assert_allclose(top.counts, np.bincount(idx, minlength=32))
    want = np.zeros((32, 16))
    np.add.at(want, np.asarray(idx), np.asarray(z))
    np.testing.assert_allclose(top.sums, want, rtol=1e-5, atol=1e-6)


def test_seam_loss_zero_for_consistent_patches_and_matches_the_metric():
    consistent = jnp.broadcast_to(jnp.array([0.2, -0.4, 0.9, 1.0]), (3, 6, 16, 16, 4))
    assert float(seam_loss(consistent)) == 0.0
    rough = _patches(jax.random.key(3), b=3, l=16)
    value = float(seam_loss(rough))
    assert value > 0.1
    np.testing.assert_allclose(value, seam_consistency(np.asarray(rough)), rtol=1e-5)


def test_hole_loss_counts_only_transparent_texels():
    target = jnp.ones((1, 6, 8, 8, 4))
    target = target.at[0, 2, :, 3, 3].set(-1.0)  # an 8-texel slit of patch 2
    opaque = jnp.ones_like(target)
    assert float(hole_loss(target, target)) == 0.0
    assert float(hole_loss(opaque, target)) == pytest.approx(2.0 * 8 / (6 * 8 * 8))
    # alpha errors on opaque texels and any RGB error do not count
    off = opaque.at[..., :3].set(-1.0).at[0, 0, 0, 0, 3].set(-1.0)
    assert float(hole_loss(off, target)) == pytest.approx(float(hole_loss(opaque, target)))
    weighted = TextureVAEConfig(channels=4, hole_weight=3.0, seam_weight=0.0)
    plain = TextureVAEConfig(channels=4, hole_weight=0.0, seam_weight=0.0)
    zero = jnp.zeros(())
    gap = texture_losses(opaque, target, zero, weighted)["loss"] - texture_losses(opaque, target, zero, plain)["loss"]
    assert float(gap) == pytest.approx(3.0 * float(hole_loss(opaque, target)))
    rgb_only = TextureVAEConfig(channels=3, hole_weight=3.0)
    assert float(texture_losses(opaque[..., :3], target[..., :3], zero, rgb_only)["hole"]) == 0.0


@pytest.mark.slow
def test_straight_through_gradients_reach_the_encoder():
    model = TextureVAE(TINY, nnx.Rngs(0))
    x = _patches(jax.random.key(4))

    def loss_fn(m):
        recon, commitment, _ = m(x)
        return texture_losses(recon, x, commitment, TINY)["loss"]

    grads = nnx.grad(loss_fn, argnums=nnx.DiffState(0, nnx.Param))(model)
    enc_grad = jax.tree.leaves(grads.enc_b)
    assert any(float(jnp.abs(g).max()) > 0 for g in enc_grad)  # through the quantiser
    assert not jax.tree.leaves(nnx.state(grads, Codebook))  # codebooks are not optimised


def test_dead_codes_are_reseeded_from_encoder_outputs():
    n = jnp.array([5.0, 0.0, 3.0, 0.0])
    m = jnp.zeros((4, 2))
    e = jnp.zeros((4, 2))
    candidates = jnp.array([[7.0, 7.0], [8.0, 8.0]])
    fresh = pick_candidates(candidates, jax.random.key(0), 4)
    n2, m2, e2 = reseed_dead_codes(n, m, e, fresh, threshold=0.5)
    np.testing.assert_array_equal(n2, [5.0, 1.0, 3.0, 1.0])
    for k in (1, 3):
        assert any(np.allclose(e2[k], c) for c in np.asarray(candidates)) and np.allclose(m2[k], e2[k])
    for k in (0, 2):
        np.testing.assert_array_equal(e2[k], [0.0, 0.0])


def test_candidates_drawn_on_sharded_batch_match_one_device():
    """Re-seeding picks the same encoder outputs whether the batch sits on one device or four."""
    from jax.sharding import NamedSharding
    from jax.sharding import PartitionSpec as P

    z = jax.random.normal(jax.random.key(1), (64, 3))
    key = jax.random.key(2)
    mesh = jax.make_mesh((4,), ("data",), devices=jax.devices()[:4])
    sharded = jax.jit(
        jax.shard_map(lambda zz: pick_candidates(zz, key, 10, "data"), mesh=mesh, in_specs=P("data"), out_specs=P())
    )
    z_sharded = jax.device_put(z, NamedSharding(mesh, P("data")))
    np.testing.assert_array_equal(sharded(z_sharded), pick_candidates(z, key, 10))


@pytest.mark.slow
def test_pure_step_trains_and_updates_codebooks():
    """A jitted step on (graphdef, params, codebooks) pytrees: loss goes down and the codebooks move."""
    model = TextureVAE(TINY, nnx.Rngs(0))
    graphdef, params, books = nnx.split(model, nnx.Param, Codebook)
    tx = optax.adam(1e-3)
    opt_state = tx.init(params)
    # smooth, learnable patches with a non-zero mean, like real RGBA atlases (an L1 loss has no
    # gradient at a zero output for zero-mean targets, so those would not test learning)
    u = jnp.linspace(0, 2 * jnp.pi, 32)
    phase = jax.random.uniform(jax.random.key(5), (4, 6, 1, 1, 4), maxval=2 * jnp.pi)
    x = 0.3 + 0.5 * jnp.sin(u[None, None, :, None, None] + phase) * jnp.cos(u[None, None, None, :, None] * 0.5 + phase)

    @jax.jit
    def step(params, books, opt_state, key):
        def loss_fn(p):
            m = nnx.merge(graphdef, p, books)
            recon, commitment, stats = m(x)
            return texture_losses(recon, x, commitment, TINY)["loss"], stats

        (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
        m = nnx.merge(graphdef, params, books)
        apply_codebook_updates(m, stats, key)
        _, _, new_books = nnx.split(m, nnx.Param, Codebook)
        return params, new_books, opt_state, loss

    losses = []
    books0 = jax.tree.map(jnp.copy, books)
    for k in range(50):
        params, books, opt_state, loss = step(params, books, opt_state, jax.random.key(k))
        losses.append(float(loss))
    assert losses[-1] < 0.8 * losses[0]
    assert not np.allclose(jax.tree.leaves(books)[0], jax.tree.leaves(books0)[0])


def test_perplexity_closed_form():
    assert float(perplexity(jnp.ones(16))) == pytest.approx(16.0, rel=1e-5)
    assert float(perplexity(jnp.array([0.0, 5.0, 0.0]))) == pytest.approx(1.0)
    assert float(perplexity(jnp.array([1.0, 1.0, 2.0]))) == pytest.approx(
        np.exp(-(0.25 * np.log(0.25) * 2 + 0.5 * np.log(0.5))), rel=1e-5
    )


def test_rarely_used_codes_are_moved_and_stay_while_used():
    """With dead_fraction, a code used far less than the mean is re-seeded and starts at the
    threshold count, so a code used at the threshold rate is not re-seeded again next step."""
    n = jnp.array([100.0, 100.0, 2.0, 100.0])
    e = jnp.arange(8.0).reshape(4, 2)
    m = e * n[:, None]
    threshold = jnp.maximum(1.0, 0.1 * n.mean())
    fresh = jnp.full((4, 2), 9.0)
    n2, m2, e2 = reseed_dead_codes(n, m, e, fresh, threshold)
    np.testing.assert_allclose(n2, [100.0, 100.0, float(threshold), 100.0])
    np.testing.assert_array_equal(e2[2], [9.0, 9.0])
    np.testing.assert_allclose(m2[2] / n2[2], e2[2])  # EMA sum / count is the code
    keep = jnp.array([0, 1, 3])
    np.testing.assert_array_equal(e2[keep], e[keep])
    # one EMA step in which the new code gets exactly `threshold` assignments keeps it
    n3, _, _ = ema_update(n2, m2, jnp.array([100.0, 100.0, float(threshold), 100.0]), m2, 0.99, 1e-5)
    assert float(n3[2]) >= float(threshold) - 1e-4
