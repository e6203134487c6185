"""Run configs: every shipped config loads; typed overrides; unknown keys and bad values are errors."""

from pathlib import Path

import pytest

from tmnet_jax.train.config import ConfigError, RunConfig, from_dict, load_config, override, to_dict

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("name", ["tiny", "chair", "table", "car", "plane"])
def test_shipped_configs_load_and_round_trip(name):
    config = load_config(CONFIGS / f"{name}.py")
    assert isinstance(config, RunConfig) and config.name == name
    assert from_dict(to_dict(config)) == config
    assert config.texture_vae.grid(config.l)[1] >= 1


def test_paper_sizes_and_car_rgb():
    chair = load_config(CONFIGS / "chair.py")
    assert chair.texture_vae.grid(256) == (32, 16) and chair.texture_vae.n_codes == 256 and chair.texture_vae.code_dim == 64
    assert load_config(CONFIGS / "car.py").texture_vae.channels == 3


def test_typed_overrides():
    config = load_config(CONFIGS / "tiny.py")
    new = override(config, ["texture_vae.n_codes=128", "texture_optimizer.learning_rate=2e-4", "texture_vae.hidden=8,16,32",
                            "name=mine", "texture_train.steps=7"])
    assert new.texture_vae.n_codes == 128 and new.texture_optimizer.learning_rate == 2e-4
    assert new.texture_vae.hidden == (8, 16, 32) and new.name == "mine" and new.texture_train.steps == 7
    assert config.texture_vae.n_codes == 64  # the original is unchanged (frozen)


@pytest.mark.parametrize(
    "assignment, message",
    [
        ("texture_vae.n_kodes=3", "unknown config key 'texture_vae.n_kodes'"),
        ("nonsense=1", "unknown config key 'nonsense'"),
        ("texture_vae.n_codes=many", "expected int"),
        ("texture_vae=3", "is a group"),
        ("steps", "key=value"),
    ],
)
def test_bad_overrides(assignment, message):
    with pytest.raises(ConfigError, match=message):
        override(load_config(CONFIGS / "tiny.py"), [assignment])


def test_bad_config_files(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "none.py")
    (tmp_path / "empty.py").write_text("x = 1\n")
    with pytest.raises(ConfigError, match="get_config"):
        load_config(tmp_path / "empty.py")
    (tmp_path / "broken.py").write_text("def get_config(:\n")
    with pytest.raises(ConfigError, match="broken.py: cannot load"):
        load_config(tmp_path / "broken.py")
    with pytest.raises(ConfigError, match="unknown config key 'texture_vae.size'"):
        from_dict({"texture_vae": {"size": 3}})
