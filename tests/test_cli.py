import json
import subprocess
import sys
from types import SimpleNamespace

import pytest

from tmnet_jax.cli import build_parser, main
from tmnet_jax.geometry import primitives as P
from tmnet_jax.geometry.mesh_io import save_mesh
from tmnet_jax.pipeline.represent import load_geometry


def tmnet(*args, cwd=None):
    """`tmnet ARGS` in a new process."""
    return subprocess.run(
        [sys.executable, "-m", "tmnet_jax.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd
    )


@pytest.fixture
def cli(capsys):
    """`tmnet ARGS` in this process: (returncode, stdout, stderr), --help's exit included."""

    def run(*args):
        capsys.readouterr()
        try:
            code = main([str(a) for a in args])
        except SystemExit as exc:
            code = exc.code
        out, err = capsys.readouterr()
        return SimpleNamespace(returncode=code, stdout=out, stderr=err)

    return run


def _command_paths(parser, prefix=()):
    """Every (sub)command path of an argparse parser, e.g. ("data", "prepare")."""
    paths = []
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                paths.append(prefix + (name,))
                paths += _command_paths(sub, prefix + (name,))
    return paths


def test_every_subcommand_has_help(cli):
    paths = _command_paths(build_parser())
    assert {
        ("demo",),
        ("represent",),
        ("register",),
        ("render",),
        ("categories",),
        ("eval", "representation"),
        ("data", "synth"),
        ("data", "prepare"),
        ("data", "info"),
        ("data", "import-sh3f"),
        ("data", "import-tmnet"),
        ("train", "texture-vae"),
        ("encode",),
        ("eval", "texture-vae"),
    } <= set(paths)
    for path in paths:
        result = cli(*path, "--help")
        assert result.returncode == 0 and "usage: tmnet" in result.stdout, path


def test_categories_lists_grids(cli):
    out = cli("categories").stdout
    assert "chair: grid 20x20x20, 2168 vertices, 4332 triangles" in out
    assert "car: grid 41x41x41, 9602 vertices, 19200 triangles" in out
    assert "plane: grid 20x14x50, 3632 vertices, 7260 triangles" in out


@pytest.mark.parametrize(
    "content, message",
    [
        ("", "bad.obj"),
        ("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
        ("v 0 0 0\nv 1 0 0\nv inf 1 0\nf 1 2 3\n", "NaN or infinite"),
    ],
)
def test_register_bad_mesh_is_one_line_without_traceback(cli, tmp_path, content, message):
    bad = tmp_path / "bad.obj"
    bad.write_text(content)
    result = cli("register", bad, "--out", tmp_path / "box.obj")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(bad) in lines[0] and message in lines[0]


def test_unknown_category_on_the_cli(cli, tmp_path):
    mesh = P.box()
    save_mesh(tmp_path / "p.obj", mesh.vertices, mesh.faces)
    result = cli("register", tmp_path / "p.obj", "--category", "sofa", "--out", tmp_path / "b.obj")
    assert result.returncode == 2 and "unknown category 'sofa'" in result.stderr and "Traceback" not in result.stderr


def test_register_writes_box_and_numbers(cli, tmp_path):
    mesh = P.cylinder(0.1, 0.5)
    save_mesh(tmp_path / "leg.obj", mesh.vertices, mesh.faces)
    result = cli("register", tmp_path / "leg.obj", "--out", tmp_path / "leg_box.ply", "--json", tmp_path / "leg.json")
    assert result.returncode == 0, result.stderr
    stats = json.loads((tmp_path / "leg.json").read_text())
    assert stats["chamfer"] < 0.01 and stats["roundtrip_error"] < 2e-3
    assert (tmp_path / "leg_box.ply").stat().st_size > 0


def test_represent_skips_a_bad_shape_and_goes_on(cli, tmp_path):
    good = tmp_path / "raw" / "good_chair"
    bad = tmp_path / "raw" / "bad_chair"
    good.mkdir(parents=True)
    bad.mkdir(parents=True)
    seat = P.box((0.5, 0.05, 0.5), center=(0, 0.45, 0))
    leg = P.cylinder(0.02, 0.43, center=(0.2, 0.215, 0.2))
    save_mesh(good / "seat.obj", seat.vertices, seat.faces)
    save_mesh(good / "leg_ver_2.obj", leg.vertices, leg.faces)
    (bad / "seat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    out = tmp_path / "out"
    result = cli("represent", good, bad, "--category", "chair", "--out", out, "--iterations", "10", "--quiet")
    assert result.returncode == 0, result.stderr
    assert "skipped" in result.stderr and "degenerate" in result.stderr and "Traceback" not in result.stderr
    report = json.loads((out / "report.json").read_text())
    assert [d["name"] for d in report["done"]] == ["good_chair"]
    assert report["failed"][0]["name"] == "bad_chair" and "degenerate" in report["failed"][0]["reason"]
    geometry = load_geometry(out / "good_chair" / "geometry.npz")
    assert list(geometry["part_names"]) == ["seat", "leg_ver_2"]
    assert geometry["vertices"].shape == (2, 2168, 3) and geometry["features"].shape == (2, 2168, 9)
    assert geometry["structure"].shape == (8, 25)
    assert (out / "good_chair" / "boxes" / "seat.obj").exists()


@pytest.mark.slow
def test_missing_texture_warning_on_the_cli(tmp_path):
    (tmp_path / "q.obj").write_text(
        "mtllib q.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nusemtl m\nf 1/1 2/2 3/3\n"
    )
    (tmp_path / "q.mtl").write_text("newmtl m\nKd 1 0 0\nmap_Kd lost.png\n")
    result = tmnet("render", tmp_path / "q.obj", "--views", "1", "--size", "16", "--out", tmp_path / "r")
    assert result.returncode == 0, result.stderr
    assert "tmnet: warning:" in result.stderr and "lost.png" in result.stderr and "Traceback" not in result.stderr


@pytest.mark.slow
def test_train_texture_vae_cli_errors_are_one_line(tmp_path, prepared_tables):
    result = tmnet(
        "train",
        "texture-vae",
        "--config",
        "tiny",
        "--data",
        prepared_tables.root,
        "--workdir",
        tmp_path,
        "--set",
        "texture_vae.n_codez=3",
    )
    assert result.returncode == 2 and "unknown config key 'texture_vae.n_codez'" in result.stderr
    assert "Traceback" not in result.stderr
    result = tmnet("train", "texture-vae", "--config", "tiny", "--data", prepared_tables.root, "--workdir", tmp_path)
    assert result.returncode == 2 and "patches are 32 px but the config says l = 64" in result.stderr
    result = tmnet("encode", "--workdir", tmp_path / "nothing", "--data", prepared_tables.root)
    assert result.returncode == 2 and "train the TextureVAE first" in result.stderr
