"""`tmnet import-checkpoint`: reference state dicts written as run stages that the normal restore code loads.

The parity fixtures' state dicts (tests/fixtures/parity/) are imported with the CLI; a fresh process loads the
stage with the code generation uses and must reproduce the reference outputs.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tmnet_jax.cli import main

FIXTURES = Path(__file__).parent / "fixtures" / "parity"
# rosinality's small top prior of the fixtures, as overrides of the packaged rosinality config.
SMALL_TOP = [
    "prior_top.height=8",
    "prior_top.width=8",
    "prior_top.n_codes=16",
    "prior_top.channel=16",
    "prior_top.n_block=2",
    "prior_top.n_res_block=2",
    "prior_top.res_channel=8",
    "prior_top.n_out_res_block=1",
]
SMALL_VQVAE = [
    "texture_vae.hidden=[8,16,32]",
    "texture_vae.top_hidden=[16]",
    "texture_vae.res_channels=8",
    "texture_vae.n_codes=16",
    "texture_vae.code_dim=8",
    "l=64",
]


def _import(weights: str, source: str, kind: str, config: str, out: Path, sets: list[str], *extra: str) -> int:
    args = ["import-checkpoint", str(FIXTURES / weights), "--from", source, "--kind", kind, "--config", config]
    return main(args + ["--out", str(out)] + [a for s in sets for a in ("--set", s)] + list(extra))


def _fresh(code: str) -> dict:
    """Run `code` in a new Python process; it prints one JSON line."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_an_imported_prior_loads_in_a_fresh_process_and_matches_the_reference(tmp_path, capsys):
    run = tmp_path / "run"
    assert (
        _import("rosinality_pixelsnail_top.weights.npz", "rosinality", "pixelsnail-top", "rosinality", run, SMALL_TOP)
        == 0
    )
    assert "pixelsnail_top_seed: 52,688 values" in capsys.readouterr().out
    record = json.loads((run / "pixelsnail_top_seed" / "import.json").read_text())
    assert record["source"] == "rosinality" and len(record["sha256"]) == 64
    code = f"""
import json, numpy as np, jax.numpy as jnp
from tmnet_jax.runs.restore import load_prior
from tmnet_jax.sampling.prior import sample
model, config, step = load_prior({str(run)!r}, "top", "seed")
io = np.load({str(FIXTURES / "rosinality_pixelsnail_top.io.npz")!r})
logits = np.asarray(model(jnp.asarray(io["codes"])))
import jax
maps = np.asarray(sample(model, None, jax.random.key(3), batch=2))
print(json.dumps({{"step": step, "rel": float(np.abs(logits - io["logits"]).max() / np.abs(io["logits"]).max()),
                  "maps": maps.tolist()}}))
"""
    first, second = _fresh(code), _fresh(code)
    assert first["step"] == 0 and first["rel"] < 1e-4
    assert first["maps"] == second["maps"]  # sampling from the imported weights is reproducible across processes


def test_an_imported_vqvae_decodes_like_the_reference(tmp_path):
    run = tmp_path / "run"
    assert _import("tmnet_vqvae.weights.npz", "tmnet-pytorch", "vqvae", "tmnet_pytorch", run, SMALL_VQVAE) == 0
    code = f"""
import json, numpy as np, jax.numpy as jnp
from tmnet_jax.runs.restore import load_texture_vaes
vaes, config = load_texture_vaes({str(run)!r})
io = np.load({str(FIXTURES / "tmnet_vqvae.io.npz")!r})
model = vaes.of(0)
out = np.asarray(model.decode_codes(jnp.asarray(io["top"]), jnp.asarray(io["bottom"])))
print(json.dumps({{"rel": float(np.abs(out - io["decoded_codes"]).max() / np.abs(io["decoded_codes"]).max())}}))
"""
    assert _fresh(code)["rel"] < 1e-4


def test_a_state_dict_that_does_not_fit_is_refused_and_nothing_is_written(tmp_path, capsys):
    run = tmp_path / "run"
    assert _import("rosinality_pixelsnail_top.weights.npz", "rosinality", "pixelsnail-top", "rosinality", run, []) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "key(s) do not fit the config" in err
    assert "horizontal.conv.conv.weight_v: file (16, 16, 2, 5), config (256, 512, 2, 5)" in err
    assert not run.exists()


def test_a_prior_is_not_imported_into_an_image_guided_config(tmp_path, capsys):
    run = tmp_path / "run"
    sets = [*SMALL_TOP, "image_condition.enabled=true"]
    assert (
        _import("rosinality_pixelsnail_top.weights.npz", "rosinality", "pixelsnail-top", "rosinality", run, sets) == 2
    )
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "not image-guided" in err and not run.exists()


def test_an_existing_checkpoint_is_not_overwritten_and_training_refuses_an_imported_stage(tmp_path, capsys):
    run = tmp_path / "run"
    args = ("rosinality_pixelsnail_top.weights.npz", "rosinality", "pixelsnail-top", "rosinality", run, SMALL_TOP)
    assert _import(*args) == 0
    assert _import(*args) == 2
    assert "already holds a checkpoint" in capsys.readouterr().err

    from tmnet_jax.runs.config import ConfigError, load_config, override
    from tmnet_jax.train.loop import run_stage
    from tmnet_jax.train.pixelsnail import prior_training

    config = override(load_config("rosinality"), SMALL_TOP)
    with pytest.raises(ConfigError, match="imported from a reference checkpoint"):
        run_stage(prior_training(config, "top", "seed"), config, [], run)


def test_the_geometry_vaes_import(tmp_path):
    """The authors' GeoVAE and SP-VAE at their sizes (state dicts regenerated from the fixtures' seeds)."""
    from parity_weights import pixels_to_images, reference_weights

    from tmnet_jax.errors import TmnetError
    from tmnet_jax.geometry.acap import FeatureNormalizer
    from tmnet_jax.runs.config import load_config
    from tmnet_jax.runs.imports import import_checkpoint
    from tmnet_jax.runs.layout import group_stage
    from tmnet_jax.runs.restore import build_part_vae, load_part_vaes, load_sp_vae, load_stage_model

    cases = json.loads((FIXTURES / "cases.json").read_text())["cases"]
    config = load_config("tmnet_pytorch")
    ranges = FeatureNormalizer.authors_chair()
    for name, kind in (("tmnet_geovae", "geovae"), ("tmnet_spvae", "spvae")):
        state = reference_weights([(k, tuple(s)) for k, s in cases[name]["keys"]], cases[name]["weights_seed"])
        np.savez(tmp_path / f"{name}.npz", **state)
        done = import_checkpoint(
            "tmnet-pytorch", kind, tmp_path / f"{name}.npz", config, tmp_path / "run", group="back", normalizer=ranges
        )
        assert done.values >= cases[name]["parameters"]
    weights = tmp_path / "tmnet_geovae.npz"
    with pytest.raises(TmnetError, match="--group must be one of back, seat, leg_ver, hand"):
        import_checkpoint("tmnet-pytorch", "geovae", weights, config, tmp_path / "run", group="legs")
    with pytest.raises(TmnetError, match="feature ranges"):
        import_checkpoint("tmnet-pytorch", "geovae", weights, config, tmp_path / "other", group="seat")
    import_checkpoint("tmnet-pytorch", "geovae", weights, config, tmp_path / "run", group="seat")  # ranges: the run's
    part_vaes = load_part_vaes(tmp_path / "run")  # groups.json and normalizer.json as training writes them
    groups = json.loads((tmp_path / "run" / "part_vae" / "groups.json").read_text())
    assert groups["trained"] == ["back", "seat"] and groups["skipped"] == ["leg_ver", "hand"]
    assert part_vaes.normalizer.to_dict() == ranges.to_dict()

    io = dict(np.load(FIXTURES / "tmnet_spvae.io.npz"))
    sp_vae, _, _ = load_sp_vae(tmp_path / "run")
    inputs = io["inputs"].reshape(len(io["inputs"]), 8, -1)
    mu = np.asarray(sp_vae.encode(inputs[..., :64], inputs[..., 64:])[0])
    assert np.abs(mu - io["mu"]).max() <= 1e-4 * np.abs(io["mu"]).max()

    io = dict(np.load(FIXTURES / "tmnet_geovae.io.npz"))
    part_vae, _, _ = load_stage_model(tmp_path / "run", group_stage("back"), build_part_vae)
    mu = np.asarray(part_vae.encode(pixels_to_images(io["feature_levels"]) * np.float32(0.95))[0])
    assert np.abs(mu - io["mu"]).max() <= 1e-4 * np.abs(io["mu"]).max()


@pytest.mark.slow
def test_a_run_of_imported_authors_checkpoints_generates_and_a_fresh_process_reproduces_it(tmp_path):
    """Every network of the authors' code imported into one run (the tmnet_pytorch config; the priors narrower
    than theirs, on their grids, to keep the test short), then `tmnet generate` twice in fresh processes."""
    from flax import nnx
    from parity_weights import reference_weights

    from tmnet_jax.geometry.categories import part_groups
    from tmnet_jax.models.convert.geometry import geovae_entries, spvae_entries
    from tmnet_jax.models.convert.pixelsnail import pixelsnail_entries
    from tmnet_jax.models.convert.state_dict import reference_shapes
    from tmnet_jax.models.convert.vqvae import vqvae_entries
    from tmnet_jax.models.part_vae import PartVAE
    from tmnet_jax.models.pixelsnail import PixelSNAIL
    from tmnet_jax.models.sp_vae import SPVAE
    from tmnet_jax.models.texture_vae import TextureVAE
    from tmnet_jax.runs.config import load_config, override

    narrow = [
        f"{level}.{field}"
        for level in ("prior_top", "prior_bottom")
        for field in ("channel=32", "res_channel=32", "n_block=1", "n_res_block=1", "cond_res_channel=32")
    ]
    config = override(load_config("tmnet_pytorch"), narrow)
    c = config
    models = {
        "vqvae": (TextureVAE(c.texture_vae, nnx.Rngs(0)), vqvae_entries(c.texture_vae, "tmnet-pytorch")),
        "pixelsnail-top": (PixelSNAIL(c.prior_top, nnx.Rngs(0)), pixelsnail_entries(c.prior_top, "tmnet-pytorch")),
        "pixelsnail-bottom": (
            PixelSNAIL(c.prior_bottom, nnx.Rngs(0)),
            pixelsnail_entries(c.prior_bottom, "tmnet-pytorch"),
        ),
        "geovae": (PartVAE(c.part_vae, c.category, nnx.Rngs(0)), geovae_entries(c.part_vae)),
        "spvae": (SPVAE(c.sp_vae, 8, c.part_vae.latent, nnx.Rngs(0)), spvae_entries(c.sp_vae)),
    }
    run, sets = tmp_path / "run", [a for s in narrow for a in ("--set", s)]
    for seed, (kind, (model, entries)) in enumerate(models.items()):
        path = tmp_path / f"{kind}.npz"
        np.savez(path, **reference_weights(reference_shapes(model, entries), seed))
        groups = list(part_groups("chair")) if kind == "geovae" else [None]
        for group in groups:
            args = ["import-checkpoint", str(path), "--from", "tmnet-pytorch", "--kind", kind, "--config"]
            args += ["tmnet_pytorch", "--out", str(run), *sets]
            args += ["--group", group, "--authors-ranges"] if group else []
            assert main(args) == 0
    outputs = []
    for k in range(2):
        out = tmp_path / f"gen{k}"
        cmd = [sys.executable, "-m", "tmnet_jax.cli", "generate", "--workdir", str(run), "--num", "2"]
        done = subprocess.run(cmd + ["--seed", "0", "--out", str(out), "--quiet"], capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-2000:]
        outputs.append(sorted((p.relative_to(out), p.read_bytes()) for p in out.rglob("*.png")))
    assert outputs[0] and outputs[0] == outputs[1]


def test_a_pth_checkpoint_is_read_with_weights_only(tmp_path):
    """With torch installed (it is not a dependency: skipped otherwise), a .pth is read with weights_only=True: the
    authors' wrapped checkpoint imports, a file that pickles other objects (rosinality's saves argparse arguments)
    is refused with one line."""
    torch = pytest.importorskip("torch")
    import argparse

    from tmnet_jax.models.convert.state_dict import ConversionError, read_state_dict

    state = {k: torch.from_numpy(v) for k, v in np.load(FIXTURES / "rosinality_pixelsnail_top.weights.npz").items()}
    wrapped = tmp_path / "ckpt_epoch10.pth"
    torch.save({"clock": {"epoch": 10}, "model_state_dict": state, "optimizer_state_dict": {}}, wrapped)
    read = read_state_dict(wrapped)
    assert set(read) == set(state) and all(np.array_equal(read[k], state[k].numpy()) for k in state)
    assert _import(str(wrapped), "rosinality", "pixelsnail-top", "rosinality", tmp_path / "run", SMALL_TOP) == 0
    pickled = tmp_path / "pixelsnail_top_001.pt"
    torch.save({"model": state, "args": argparse.Namespace(hier="top")}, pickled)
    with pytest.raises(ConversionError, match="not loadable with weights_only=True"):
        read_state_dict(pickled)
