"""PartVAE (mesh convolutions), SP-VAE, their stages, and geometry-only generation."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx
from micro_config import set_flags

from tmnet_jax.cli import main
from tmnet_jax.errors import TmnetError
from tmnet_jax.fileio import read_npz
from tmnet_jax.geometry.box import template_box
from tmnet_jax.geometry.categories import get_category, part_groups
from tmnet_jax.geometry.structure import StructureLayout
from tmnet_jax.models.part_vae import MeshConv, PartVAE, PartVAEConfig, gaussian_kl, neighbourhood
from tmnet_jax.models.sp_vae import SPVAE, SPVAEConfig, shape_statistics, sp_vae_losses

# the micro config's PartVAEs and SP-VAE, 6 steps each, checkpointed every 3
GEOMETRY = [
    f"{stage}.{k}={v}"
    for stage in ("part_vae_train", "sp_vae_train")
    for k, v in (("steps", 6), ("checkpoint_every", 3))
]
GEOMETRY += ["part_vae_optimizer.learning_rate=1e-3", "sp_vae_optimizer.learning_rate=1e-3"]


def _adjacency(category: str) -> np.ndarray:
    box = template_box(category)
    a = np.zeros((box.num_vertices,) * 2)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        a[box.faces[:, i], box.faces[:, j]] = a[box.faces[:, j], box.faces[:, i]] = 1.0
    return a


def test_neighbourhood_is_the_template_one_ring():
    index, mask = neighbourhood("chair")
    a = _adjacency("chair")
    rebuilt = np.zeros_like(a)
    rows = np.repeat(np.arange(len(index)), index.shape[1])
    rebuilt[rows[mask.ravel() > 0], index.ravel()[mask.ravel() > 0]] = 1.0
    np.testing.assert_array_equal(rebuilt, a)
    assert mask.sum(1).min() >= 3


@pytest.mark.parametrize("kind", ["sdm", "graph"])
def test_mesh_convolutions_match_their_dense_formulas(kind):
    a = _adjacency("chair")
    conv = MeshConv("chair", 9, 5, kind, nnx.Rngs(0))
    conv.bias[...] = jnp.arange(5.0)
    x = np.random.default_rng(0).normal(size=(2, len(a), 9)).astype(np.float32)
    degree = a.sum(1)
    if kind == "sdm":
        expected = (
            x @ np.asarray(conv.w_self[...]) + (a / degree[:, None]) @ x @ np.asarray(conv.w_nb[...]) + np.arange(5.0)
        )
    else:
        d = degree + 1.0
        norm = (a + np.eye(len(a))) / np.sqrt(d[:, None] * d[None, :])
        expected = norm @ x @ np.asarray(conv.w_self[...]) + np.arange(5.0)
    np.testing.assert_allclose(np.asarray(conv(jnp.asarray(x))), expected, rtol=1e-4, atol=1e-4)


def test_untrained_part_vae_decodes_the_training_mean_and_stays_in_range():
    mean = np.random.default_rng(1).uniform(-0.9, 0.9, size=(2168, 9)).astype(np.float32)
    model = PartVAE(PartVAEConfig(latent=16), "chair", nnx.Rngs(0), mean)
    z = jax.random.normal(jax.random.key(0), (3, 16)) * 5
    out = np.asarray(model.decode(z))
    np.testing.assert_allclose(out, np.broadcast_to(mean, out.shape), atol=1e-5)
    recon, mu, logvar = model(jnp.asarray(mean[None]), jax.random.key(1))
    assert recon.shape == (1, 2168, 9) and mu.shape == logvar.shape == (1, 16)
    assert float(jnp.abs(recon).max()) < 1.0
    np.testing.assert_allclose(gaussian_kl(jnp.zeros((1, 4)), jnp.zeros((1, 4))), [0.0])
    assert float(gaussian_kl(jnp.ones((1, 4)), jnp.zeros((1, 4)))[0]) == pytest.approx(2.0)


def _shape_batch(rng, shapes: int = 5, n: int = 8, d: int = 6):
    layout = StructureLayout(n)
    structure = np.zeros((shapes, n, layout.size), np.float32)
    exists = rng.random((shapes, n)) < 0.7
    exists[:, 0] = True
    structure[..., 0] = exists
    structure[..., layout.supports] = rng.random((shapes, n, n)) < 0.3
    structure[..., layout.center] = rng.normal(size=(shapes, n, 3))
    structure[..., layout.plane] = [1, 0, 0, 0.1]
    structure[~exists] = 0.0
    latents = (rng.normal(size=(shapes, n, d)) * 3 + 1).astype(np.float32) * exists[..., None]
    return latents, structure


def test_sp_vae_statistics_standardisation_and_losses():
    rng = np.random.default_rng(0)
    latents, structure = _shape_batch(rng)
    stats = shape_statistics(latents, structure)
    exists = structure[..., 0] > 0.5
    part = 0  # present in every shape
    np.testing.assert_allclose(stats["latent_mean"][part], latents[:, part].mean(0), rtol=1e-5)
    model = SPVAE(SPVAEConfig(hidden=(32,), latent=4), 8, 6, nnx.Rngs(0))
    model.set_statistics(stats)
    x = np.asarray(model.standardise(jnp.asarray(latents), jnp.asarray(structure)))
    assert np.all(x[~exists] == 0.0)
    np.testing.assert_allclose(x[exists][:, :6].mean(0), 0.0, atol=0.35)  # standardised per part
    # a perfect output (binary entries as confident logits) has ~zero loss terms
    perfect = x.copy()
    binary = np.flatnonzero(model.binary) + 6
    perfect[..., binary] = np.where(x[..., binary] > 0.5, 30.0, -30.0)
    losses = sp_vae_losses(
        model,
        jnp.asarray(perfect),
        jnp.asarray(latents),
        jnp.asarray(structure),
        jnp.zeros((5, 4)),
        jnp.zeros((5, 4)),
        jnp.int32(0),
    )
    assert float(losses["continuous"]) < 1e-8 and float(losses["latent"]) < 1e-8 and float(losses["binary_ce"]) < 1e-8
    assert float(losses["exists_accuracy"]) == 1.0
    wrong = perfect.copy()
    wrong[..., 6] *= -1  # every existence flipped
    assert (
        float(
            sp_vae_losses(
                model,
                jnp.asarray(wrong),
                jnp.asarray(latents),
                jnp.asarray(structure),
                jnp.zeros((5, 4)),
                jnp.zeros((5, 4)),
                jnp.int32(0),
            )["exists_accuracy"]
        )
        == 0.0
    )


def test_part_groups_share_left_right_and_numbered_copies():
    assert part_groups("chair") == {
        "back": ("back",),
        "seat": ("seat",),
        "leg_ver": ("leg_ver_1", "leg_ver_2", "leg_ver_3", "leg_ver_4"),
        "hand": ("hand_1", "hand_2"),
    }
    assert len(part_groups("chair", share=False)) == 8
    assert part_groups("table")["leg"] == tuple(f"left_leg{i}" for i in range(1, 5)) + tuple(
        f"right_leg{i}" for i in range(1, 5)
    )


@pytest.fixture(scope="module")
def geometry_run(prepared_tables, micro_config_file, tmp_path_factory):
    run = tmp_path_factory.mktemp("geometry_run") / "run"
    common = [
        "--config",
        str(micro_config_file),
        *set_flags(*GEOMETRY),
        "--data",
        str(prepared_tables.root),
        "--workdir",
        str(run),
        "--quiet",
    ]
    assert main(["train", "part-vae", *common]) == 0
    assert main(["train", "sp-vae", *common]) == 0
    return run, common


@pytest.mark.slow
def test_stages_write_groups_latents_and_evaluations(prepared_tables, geometry_run, capsys):
    run, common = geometry_run
    groups = json.loads((run / "part_vae" / "groups.json").read_text())
    assert groups["trained"] == ["surface", "leg"] and groups["skipped"] == []
    latents = read_npz(run / "part_vae" / "latents.npz")
    assert sorted(latents) == prepared_tables.shapes
    exists = prepared_tables.geometry(prepared_tables.shapes[0])["exists"].astype(bool)
    first = latents[prepared_tables.shapes[0]]
    assert first.shape == (9, 8) and np.all(first[~exists] == 0) and np.all(np.isfinite(first))
    part_eval = json.loads((run / "part_vae" / "eval.json").read_text())
    assert part_eval["parts"] > 0 and 0 < part_eval["roundtrip_error"] < part_eval["vertex_error"]
    sp_eval = json.loads((run / "sp_vae" / "eval.json").read_text())
    assert 0 <= sp_eval["codes"]["exists_accuracy"] <= 1 and sp_eval["shapes"]["chamfer"] > 0
    # a second run resumes: nothing left to train
    capsys.readouterr()
    assert main(["train", "sp-vae", *common, "--no-eval"]) == 0
    assert "already trained to step 6" in capsys.readouterr().out


@pytest.mark.slow
def test_unknown_group_and_missing_latents_are_clear_errors(prepared_tables, geometry_run, tmp_path, capsys):
    _, common = geometry_run
    assert main(["train", "part-vae", *common, "--group", "wing"]) == 2
    assert "unknown part group(s) wing; groups: surface, leg" in capsys.readouterr().err
    fresh = [*common[:-3], "--workdir", str(tmp_path / "empty"), "--quiet"]
    assert main(["train", "sp-vae", *fresh]) == 2
    assert "latents.npz: missing; train the PartVAEs first" in capsys.readouterr().err
    with pytest.raises(TmnetError, match="groups.json: missing"):
        from tmnet_jax.sampling.geometry import GeometryModel

        GeometryModel.load(tmp_path / "empty")


@pytest.mark.slow
def test_decoded_shapes_always_hold_the_configured_seed_part(geometry_run):
    """The seed part is forced into every decoded shape, whichever part the run's seed_part names (its texture
    conditions the others): here a code whose every part is switched off."""
    from dataclasses import replace

    from tmnet_jax.models.sp_vae import decode_shapes
    from tmnet_jax.sampling.geometry import GeometryModel

    run, _ = geometry_run
    model = GeometryModel.load(run)
    code = decode_shapes(model.sp_vae, model.sample_latents(1, seed=3))
    layout = StructureLayout(code.structure.shape[1])
    structure = np.array(code.structure)
    structure[:, :, layout.exists] = 0.0
    off = replace(code, structure=structure)
    for seed_part in ("surface", "left_leg1"):
        seeded = GeometryModel(model.part_vaes, model.sp_vae, replace(model.config, seed_part=seed_part))
        shape = seeded.decode_code(off, 0)
        assert [get_category("table").parts[i] for i in np.flatnonzero(shape.exists)] == [seed_part]


def _generate(run: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "tmnet_jax.cli",
            "generate",
            "--geometry-only",
            "--workdir",
            str(run),
            "--out",
            str(out),
            "--quiet",
            *extra,
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )


@pytest.mark.slow
def test_generate_geometry_in_fresh_processes_is_reproducible(prepared_tables, geometry_run, tmp_path):
    run, _ = geometry_run
    _generate(run, tmp_path / "a", "--num", "3", "--seed", "7", "--data", str(prepared_tables.root))
    _generate(run, tmp_path / "b", "--num", "2", "--seed", "7")
    summary = json.loads((tmp_path / "a" / "summary.json").read_text())
    checks = summary["checks"]
    assert checks["samples"] == checks["finite"] == checks["in_unit_cube"] == 3
    assert checks["floor_part_gap"].get("max", 0.0) <= 1e-9  # floor parts moved to one floor
    assert checks["mirror_error"].get("max", 0.0) <= 1e-9
    assert summary["novelty"]["nearest_training"]["count"] == 3
    for k in range(2):  # sample k depends only on (seed, k)
        name = f"shape_7_{k:04d}"
        assert (tmp_path / "a" / name / "shape.obj").read_text() == (tmp_path / "b" / name / "shape.obj").read_text()
        record = json.loads((tmp_path / "a" / name / "structure.json").read_text())
        assert "surface" in record["parts"]
        assert (tmp_path / "a" / name / "parts" / "surface.obj").exists()
    assert (tmp_path / "a" / "contact_sheet.png").stat().st_size > 0
    other = _generate(run, tmp_path / "c", "--num", "1", "--seed", "8")
    assert (tmp_path / "c" / "shape_8_0000" / "shape.obj").read_text() != (
        tmp_path / "a" / "shape_7_0000" / "shape.obj"
    ).read_text()
    assert "1 shapes in" in other.stdout
