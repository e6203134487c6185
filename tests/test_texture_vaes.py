"""The ablation switch `texture_vaes`: one TextureVAE for every part, or one per part (the paper's Algorithm 1)."""

from __future__ import annotations

import json
from dataclasses import replace

import jax
import numpy as np
import pytest
from micro_config import micro

from tmnet_jax.data.loaders import TexturePatchSource
from tmnet_jax.models.pure import split_model
from tmnet_jax.models.texture_vae import reconstruct
from tmnet_jax.runs.config import ConfigError, validate
from tmnet_jax.runs.restore import load_texture_vaes


def per_part_config():
    return micro(
        "texture_train.steps=1",
        "texture_train.checkpoint_every=1",
        "texture_vaes=per_part",
        "others_priors=per_part",
        "prior_geometry=descriptor",
        *(f"{s}.{k}=1" for s in ("prior_top_train", "prior_bottom_train") for k in ("steps", "checkpoint_every")),
    )


def _params(model) -> np.ndarray:
    return np.concatenate([np.ravel(x) for x in jax.tree.leaves(split_model(model)[1])])


def test_one_texture_vae_per_part_needs_one_prior_per_part():
    with pytest.raises(ConfigError, match='texture_vaes: "per_part" needs others_priors "per_part"'):
        validate(replace(per_part_config(), others_priors="shared"))
    with pytest.raises(ConfigError, match="texture_vaes: must be one of shared, per_part"):
        validate(replace(per_part_config(), texture_vaes="each"))


@pytest.mark.slow
def test_per_part_texture_vaes_train_on_their_part_and_serve_encoding_and_decoding(prepared_tables, tmp_path):
    """Each part present in the training split gets its own TextureVAE, trained on that part's patches only
    (the models then differ: they start from the same initialisation); the encoded maps of a
    part are its own model's; a part without training data is served by the seed part's model; the stage
    evaluation and generation's decoding go through each part's model."""
    from tmnet_jax.runs.priors import PriorPlan
    from tmnet_jax.sampling.textures import TextureModel
    from tmnet_jax.train.encode import encode_dataset
    from tmnet_jax.train.texture_vae import train_texture_vae

    config = per_part_config()
    run = tmp_path / "run"
    summary = train_texture_vae(config, prepared_tables, run, progress=False)
    present = [p for p in prepared_tables.parts if len(TexturePatchSource(prepared_tables, "train", [p]))]
    absent = [p for p in prepared_tables.parts if p not in present]
    assert summary["trained"] == present and set(summary["skipped"]) == set(absent) and absent
    assert json.loads((run / "texture_vae" / "parts.json").read_text())["trained"] == present
    for part in present:
        assert summary["parts"][part]["trained_steps"] == 1
        assert (run / "texture_vae" / part / "checkpoints" / "1").is_dir()
    assert not (run / "texture_vae" / "checkpoints").exists()

    vaes, restored = load_texture_vaes(run)
    assert vaes.per_part and set(vaes.models) == set(present) and restored.texture_vaes == "per_part"
    seed = PriorPlan.of(config).seed_name
    assert vaes.of(prepared_tables.parts.index(absent[0])) is vaes.models[seed]
    surface, leg = (prepared_tables.parts.index(p) for p in ("surface", "left_leg1"))
    assert not np.allclose(_params(vaes.of(surface)), _params(vaes.of(leg)))

    encode_dataset(run, prepared_tables, progress=False)
    name = prepared_tables.split("train")[0]
    with np.load(run / "encoded" / f"{name}.npz") as data:
        parts, top, data_bottom = data["parts"].tolist(), data["top"], data["bottom"]
    source = TexturePatchSource(prepared_tables, "train")
    patches = {int(x["part"]): x["patches"] for x in (source[i] for i, (s, _) in enumerate(source.items) if s == name)}
    for k, part in enumerate(parts):
        own = reconstruct(vaes.of(part), patches[part][None])[1][0][0]
        np.testing.assert_array_equal(top[k], own)
    other = next(p for p in parts if vaes.key_of(p) != vaes.key_of(parts[0]))
    k = parts.index(other)
    wrong = reconstruct(vaes.of(parts[0]), patches[other][None])[1][0][0]
    assert not np.array_equal(top[k], wrong)

    index = json.loads((run / "encoded" / "index.json").read_text())
    assert set(index["checkpoint_step"]) == set(present)

    from tmnet_jax.eval.stages import evaluate_texture_vae

    report = evaluate_texture_vae(vaes, prepared_tables, "test")
    assert report["models"] >= 1 and np.isfinite(report["psnr"])

    # generation decodes each part's sampled maps with that part's model (`TextureModel.decode`)
    textures = TextureModel(vaes, {}, config, "texture_vae")
    maps = top[k][None], data_bottom[k][None]
    decoded = textures.decode(maps, [other])[0]
    np.testing.assert_allclose(decoded, reconstruct(vaes.of(other), patches[other][None])[0][0], atol=1e-5)
    assert not np.allclose(decoded, textures.decode(maps, [parts[0]])[0], atol=1e-3)
