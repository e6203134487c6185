"""The counter-hash dropout: Bernoulli masks of the right rate, independent across elements and keys, reproducible."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.models.dropout import Dropout, hash_bits, keep_mask


@pytest.mark.parametrize("rate", [0.1, 0.5])
def test_keep_mask_has_the_rate(rate):
    mask = np.asarray(keep_mask(jax.random.key(0), rate, (64, 128, 128)))
    n = mask.size
    sigma = np.sqrt(rate * (1 - rate) / n)
    assert abs((1 - mask.mean()) - rate) < 5 * sigma


def test_masks_are_independent_across_elements_and_keys():
    a = np.asarray(keep_mask(jax.random.key(0), 0.5, (256, 256)), np.float64)
    b = np.asarray(keep_mask(jax.random.key(1), 0.5, (256, 256)), np.float64)
    limit = 5 / np.sqrt(a.size)  # correlations of independent fair coins are within this
    for x, y in ((a[:, 1:], a[:, :-1]), (a[1:], a[:-1]), (a, b), (a[:, :128], a[:, 128:])):
        assert abs(np.corrcoef(x.ravel(), y.ravel())[0, 1]) < limit
    # every bit of the words is a fair coin
    bits = np.asarray(hash_bits(jax.random.key(2), (512, 512)))
    ones = (bits[..., None] >> np.arange(32, dtype=np.uint32)) & 1
    assert np.all(np.abs(ones.mean(axis=(0, 1)) - 0.5) < 5 * 0.5 / 512)


def test_masks_are_reproducible_and_shape_aware():
    key = jax.random.key(3)
    np.testing.assert_array_equal(np.asarray(keep_mask(key, 0.1, (8, 9))), np.asarray(keep_mask(key, 0.1, (8, 9))))
    # under jit and eagerly the same words
    np.testing.assert_array_equal(
        np.asarray(jax.jit(hash_bits, static_argnums=1)(key, (5, 7))), np.asarray(hash_bits(key, (5, 7)))
    )
    flat = np.asarray(hash_bits(key, (35,)))
    np.testing.assert_array_equal(np.asarray(hash_bits(key, (5, 7))).ravel(), flat)  # the row-major index


def test_dropout_scales_kept_values_and_its_gradient_is_the_mask():
    layer = Dropout(0.25)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(32, 64)).astype(np.float32))
    np.testing.assert_array_equal(np.asarray(layer(x, deterministic=True)), np.asarray(x))
    y = np.asarray(layer(x, deterministic=False, rngs=nnx.Rngs(dropout=5)))
    kept = y != 0
    np.testing.assert_allclose(y[kept], np.asarray(x)[kept] / 0.75, rtol=1e-6)
    grad = np.asarray(jax.grad(lambda x: jnp.sum(layer(x, deterministic=False, rngs=nnx.Rngs(dropout=5))))(x))
    np.testing.assert_allclose(grad, kept / 0.75, rtol=1e-6)
    assert Dropout(0.0)(x, deterministic=False) is x
    with pytest.raises(ValueError, match="rngs"):
        layer(x, deterministic=False)
    with pytest.raises(ValueError, match="rate"):
        Dropout(1.0)
