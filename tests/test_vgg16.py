"""VGG16 (torchvision layout) and seed-texture features: torchvision keys and parameter
count, .npz loading against a NumPy NCHW reference, loader errors, alpha handling."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from tmnet_jax.errors import ShapeError, TmnetError
from tmnet_jax.models.texture_features import premultiplied_rgb, seed_texture_features
from tmnet_jax.models.vgg16 import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    VGG16,
    VGG16Config,
    WeightsError,
    count_params,
    load_vgg16,
    torchvision_keys,
)

NARROW = VGG16Config(widths=((4, 4), (8, 8), (8, 8, 8), (12, 12, 12), (16, 16, 16)), hidden=32, classes=10)


def _random_state_dict(config: VGG16Config, seed: int = 0) -> dict[str, np.ndarray]:
    """Random arrays in torchvision's key layout and shapes (He-scaled: activations stay O(1))."""
    rng = np.random.default_rng(seed)
    sd = {}
    for key, shape in torchvision_keys(config).items():
        if key.endswith(".bias"):
            sd[key] = (0.1 * rng.standard_normal(shape)).astype(np.float32)
        else:
            fan_in = int(np.prod(shape[1:]))
            sd[key] = (rng.standard_normal(shape) * np.sqrt(2.0 / fan_in)).astype(np.float32)
    return sd


@pytest.fixture(scope="module")
def narrow_npz(tmp_path_factory):
    sd = _random_state_dict(NARROW)
    path = tmp_path_factory.mktemp("vgg") / "vgg16_narrow.npz"
    np.savez(path, **sd)
    return path, sd


@pytest.fixture(scope="module")
def imagenet_head(tmp_path_factory):
    """The narrow conv trunk with the default 1000-class head, loaded from a random .npz
    (loading is much faster than random init, which compiles one sampler per shape)."""
    config = VGG16Config(widths=NARROW.widths, hidden=16)
    path = tmp_path_factory.mktemp("vgg") / "vgg16_head.npz"
    np.savez(path, **_random_state_dict(config, seed=5))
    return load_vgg16(path, config)


def _reference(sd: dict[str, np.ndarray], config: VGG16Config, images_nhwc: np.ndarray) -> np.ndarray:
    """Straightforward float64 NumPy forward pass of torchvision's VGG16 on NCHW."""
    x = images_nhwc.astype(np.float64).transpose(0, 3, 1, 2)
    x = (x - np.array(IMAGENET_MEAN)[None, :, None, None]) / np.array(IMAGENET_STD)[None, :, None, None]
    slot = 0
    for stage in config.widths:
        for _ in stage:
            w, b = sd[f"features.{slot}.weight"].astype(np.float64), sd[f"features.{slot}.bias"].astype(np.float64)
            n, _, h, wd = x.shape
            xp = np.pad(x, ((0, 0), (0, 0), (1, 1), (1, 1)))
            out = np.zeros((n, w.shape[0], h, wd))
            for ky in range(3):
                for kx in range(3):
                    out += np.einsum("oi,nihw->nohw", w[:, :, ky, kx], xp[:, :, ky : ky + h, kx : kx + wd])
            x = np.maximum(out + b[None, :, None, None], 0.0)
            slot += 2
        n, c, h, wd = x.shape
        x = x[:, :, : h // 2 * 2, : wd // 2 * 2].reshape(n, c, h // 2, 2, wd // 2, 2).max(axis=(3, 5))
        slot += 1
    n, c, h, wd = x.shape
    p = config.pool
    pooled = np.zeros((n, c, p, p))
    for i in range(p):
        h0, h1 = (i * h) // p, -(-((i + 1) * h) // p)
        for j in range(p):
            w0, w1 = (j * wd) // p, -(-((j + 1) * wd) // p)
            pooled[:, :, i, j] = x[:, :, h0:h1, w0:w1].mean(axis=(2, 3))
    z = pooled.reshape(n, -1)  # torch.flatten of NCHW: channel-major
    for j in range(3):
        z = z @ sd[f"classifier.{3 * j}.weight"].astype(np.float64).T + sd[f"classifier.{3 * j}.bias"]
        if j < 2:
            z = np.maximum(z, 0.0)
    return z


def test_torchvision_key_layout_and_full_parameter_count():
    keys = torchvision_keys()
    convs = [int(k.split(".")[1]) for k in keys if k.startswith("features.") and k.endswith(".weight")]
    assert convs == [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]
    assert len(keys) == 32
    assert keys["features.0.weight"] == (64, 3, 3, 3) and keys["features.28.bias"] == (512,)
    assert keys["classifier.0.weight"] == (4096, 25088) and keys["classifier.3.weight"] == (4096, 4096)
    assert keys["classifier.6.weight"] == (1000, 4096) and keys["classifier.6.bias"] == (1000,)
    model = nnx.eval_shape(lambda: VGG16(VGG16Config(), nnx.Rngs(0)))
    assert count_params(model) == 138_357_544 == sum(int(np.prod(s)) for s in keys.values())


@pytest.mark.parametrize("size", [(32, 32), (72, 104)])
def test_loaded_model_matches_numpy_reference(narrow_npz, size):
    path, sd = narrow_npz
    model = load_vgg16(path, NARROW)
    images = np.random.default_rng(1).uniform(0.0, 1.0, (2,) + size + (3,)).astype(np.float32)
    logits, pooled = model(jnp.asarray(images), features=True)
    assert logits.shape == (2, 10) and pooled.shape == (2, 7, 7, 16)
    ref = _reference(sd, NARROW, images)
    assert np.abs(ref).max() > 0.1  # a non-trivial output
    np.testing.assert_allclose(np.asarray(logits), ref, rtol=0, atol=1e-4)


def test_resize_and_input_checks(narrow_npz):
    model = load_vgg16(narrow_npz[0], NARROW)
    small = jax.random.uniform(jax.random.key(0), (1, 16, 16, 3))
    with pytest.raises(ShapeError, match="smaller than 32"):
        model(small)
    with pytest.raises(ShapeError, match="RGB"):
        model(jnp.zeros((1, 32, 32, 4)))
    resized = jax.image.resize(small, (1, 224, 224, 3), method="bilinear")
    np.testing.assert_allclose(np.asarray(model(small, resize=True)), np.asarray(model(resized)), atol=1e-5)


def test_loader_errors_name_file_and_key(narrow_npz, tmp_path):
    _, sd = narrow_npz
    missing = dict(sd)
    del missing["features.7.weight"]
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(WeightsError, match=r"missing\.npz: missing key 'features\.7\.weight'"):
        load_vgg16(tmp_path / "missing.npz", NARROW)

    wrong = dict(sd, **{"classifier.0.weight": sd["classifier.0.weight"][:, :-1]})
    np.savez(tmp_path / "wrong.npz", **wrong)
    with pytest.raises(
        WeightsError, match=r"wrong\.npz: key 'classifier\.0\.weight' has shape \(32, 783\), expected \(32, 784\)"
    ):
        load_vgg16(tmp_path / "wrong.npz", NARROW)

    np.savez(tmp_path / "extra.npz", **sd, **{"features.1.running_mean": np.zeros(4, np.float32)})
    with pytest.raises(WeightsError, match=r"unexpected key 'features\.1\.running_mean'"):
        load_vgg16(tmp_path / "extra.npz", NARROW)

    with pytest.raises(WeightsError, match=r"nothere\.npz: no such weights file"):
        load_vgg16(tmp_path / "nothere.npz", NARROW)
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(WeightsError, match=r"junk\.npz: cannot read"):
        load_vgg16(tmp_path / "junk.npz", NARROW)
    # the full-size config rejects the narrow file at its first conv
    with pytest.raises(TmnetError, match=r"'features\.0\.weight' has shape \(4, 3, 3, 3\), expected \(64, 3, 3, 3\)"):
        load_vgg16(narrow_npz[0])


def _parts(key, b, l=32, channels=4):
    return jax.random.uniform(key, (b, 6, l, l, channels), minval=-1.0, maxval=1.0)


@pytest.mark.slow
def test_seed_texture_features_shapes_order_and_alpha(imagenet_head):
    trunk = imagenet_head  # default 1000-class head
    patches = _parts(jax.random.key(2), 2)
    feats = seed_texture_features(patches, trunk)
    assert feats.shape == (2, 6000)
    single = seed_texture_features(patches[1], trunk)
    assert single.shape == (6000,)
    np.testing.assert_allclose(np.asarray(single), np.asarray(feats[1]), atol=1e-5)

    # block k is patch k's logits of the premultiplied RGB, resized to 224
    rgb = premultiplied_rgb(patches).reshape(12, 32, 32, 3)
    per_patch = trunk(rgb, resize=True)
    np.testing.assert_allclose(np.asarray(feats), np.asarray(per_patch).reshape(2, 6000), atol=1e-5)

    # premultiplied by the thresholded alpha: colors of transparent texels do not matter ...
    transparent = patches[..., 3:] <= 0
    scrambled = jnp.where(transparent, _parts(jax.random.key(3), 2), patches)
    scrambled = scrambled.at[..., 3].set(patches[..., 3])
    np.testing.assert_allclose(np.asarray(seed_texture_features(scrambled, trunk)), np.asarray(feats), atol=1e-5)
    # ... they are black; opaque texels keep their color whatever their alpha above 0
    pm = np.asarray(premultiplied_rgb(patches))
    t = np.asarray(transparent[..., 0])
    assert np.all(pm[t] == 0.0)
    np.testing.assert_allclose(pm[~t], (np.asarray(patches[..., :3])[~t] + 1) / 2, atol=1e-6)
    # a fully transparent part gives the features of black patches
    clear = patches.at[..., 3].set(-1.0)
    black = trunk(jnp.zeros((12, 224, 224, 3)))
    np.testing.assert_allclose(
        np.asarray(seed_texture_features(clear, trunk)), np.asarray(black).reshape(2, 6000), atol=1e-5
    )


def test_seed_texture_features_rgb_parts_and_bad_shapes(narrow_npz):
    trunk = load_vgg16(narrow_npz[0], NARROW)
    cars = _parts(jax.random.key(4), 1, channels=3)
    out = seed_texture_features(cars, trunk, resize=False)
    assert out.shape == (1, 6 * NARROW.classes)
    expected = trunk((cars[0] + 1) / 2)
    np.testing.assert_allclose(np.asarray(out[0]), np.asarray(expected).reshape(-1), atol=1e-5)
    with pytest.raises(ShapeError, match=r"\(B, 6, l, l, C\)"):
        seed_texture_features(jnp.zeros((2, 5, 32, 32, 4)), trunk)
    with pytest.raises(ShapeError, match="last axis 4 or 3"):
        seed_texture_features(jnp.zeros((6, 32, 32, 2)), trunk)
