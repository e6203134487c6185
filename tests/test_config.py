"""Run configs: every shipped config loads; typed overrides; unknown keys and bad values are errors."""

from pathlib import Path

import pytest

from tmnet_jax.runs.config import (
    ConfigError,
    RunConfig,
    config_source,
    from_dict,
    load_config,
    override,
    packaged_configs,
    to_dict,
)


@pytest.mark.parametrize("name", ["tiny", "chair", "table", "car", "plane"])
def test_shipped_configs_load_and_round_trip(name):
    config = load_config(name)
    assert isinstance(config, RunConfig) and config.name == name
    assert from_dict(to_dict(config)) == config
    assert config.texture_vae.grid(config.l)[1] >= 1


def test_paper_sizes_and_car_rgb():
    chair = load_config("chair")
    assert (
        chair.texture_vae.grid(256) == (32, 16)
        and chair.texture_vae.n_codes == 256
        and chair.texture_vae.code_dim == 64
    )
    assert load_config("car").texture_vae.channels == 3


def test_typed_overrides():
    config = load_config("tiny")
    new = override(
        config,
        [
            "texture_vae.n_codes=128",
            "texture_optimizer.learning_rate=2e-4",
            "texture_vae.hidden=8,16,32",
            "name=mine",
            "texture_train.steps=7",
        ],
    )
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
        override(load_config("tiny"), [assignment])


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


def test_packaged_names_and_paths(tmp_path, monkeypatch):
    assert packaged_configs() == [
        *("car", "chair", "demo_chair", "plane", "real_chair", "real_table", "rosinality", "table", "tiny"),
        *("tiny_car", "tiny_plane", "tiny_table", "tmnet_pytorch"),
    ]
    for category in ("table", "car", "plane"):  # the tiny config of every category: its parts and channels
        config = load_config(f"tiny_{category}")
        assert config.category == category and config.l == load_config("tiny").l
        assert config.texture_vae.channels == (3 if category == "car" else 4)
    real_table, real_chair = load_config("real_table"), load_config("real_chair")
    assert real_table.category == "table" and real_table.part_vae == real_chair.part_vae  # sizes as for chairs
    packaged = config_source("tiny")
    assert (
        packaged.name == "tiny.py" and packaged.parent.name == "configs" and packaged.parent.parent.name == "tmnet_jax"
    )
    assert load_config(packaged) == load_config("tiny")  # a path works as well as the name
    mine = tmp_path / "mine.py"
    mine.write_text(packaged.read_text().replace('name="tiny"', 'name="mine"'))
    assert load_config(mine).name == "mine" and load_config(str(mine)).name == "mine"
    monkeypatch.chdir(tmp_path)  # from any folder
    assert load_config("tiny").name == "tiny"
    with pytest.raises(ConfigError, match="neither a config file nor a packaged config .packaged: car, chair"):
        load_config("tinny")
    with pytest.raises(ConfigError, match="config file does not exist"):
        load_config(tmp_path / "missing.py")


def test_every_validation_rule_is_documented():
    from tmnet_jax.runs.config import RULES

    text = (Path(__file__).resolve().parents[1] / "docs" / "training.md").read_text()
    missing = [
        f"{cls.__name__}.{f}"
        for cls, rules in RULES.items()
        for f, (d, _) in rules.items()
        if f"`{f}`: {d}" not in text
    ]
    assert not missing, f"docs/training.md lacks the valid values of {missing}"
