"""A non-editable install works on its own: the package (configs included) built as a wheel, installed
into a fresh virtual environment and run from a folder outside the checkout. Its `tmnet demo` at micro size
is also the test of the demo's whole chain."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# the tiny config (the demo's default) at micro size, so that the whole demo takes a minute or two;
# 13 chairs: the first number of chairs whose split has a test chair
MICRO = [
    "texture_vae.hidden=8,16",
    "texture_vae.res_channels=8",
    "texture_vae.res_blocks=1",
    "texture_vae.n_codes=16",
    "texture_vae.code_dim=8",
    "part_vae.channels=9",
    "part_vae.latent=8",
    "sp_vae.hidden=32",
    "sp_vae.latent=4",
    *[
        f"{prior}.{k}={v}"
        for prior in ("prior_top", "prior_bottom")
        for k, v in (("channel", 8), ("res_channel", 8), ("n_block", 1), ("n_res_block", 1), ("kernel_size", 3))
    ],
    "prior_top.n_head=2",
    "prior_top.cond_hidden=16,8",
    "prior_bottom.n_cond_res_block=1",
    "prior_bottom.cond_res_channel=8",
    *[
        f"{stage}.{k}={v}"
        for stage in ("part_vae_train", "sp_vae_train", "texture_train", "prior_top_train", "prior_bottom_train")
        for k, v in (("steps", 4), ("batch_size", 4))
    ],
]


# the shipped run, loaded by name from the installed package: one textured chair with finite, varied atlases
SHIPPED_CHAIR = """
import json
import numpy as np
from tmnet_jax.inference import load_run

run = load_run("demo-chair")
shape = run.generate_one(0, seed=0)
for part, texture in shape.textures.items():
    patches = np.asarray(texture["patches"], np.float64)  # (6, l, l, 4) in [-1, 1]
    assert np.isfinite(patches).all() and patches[..., :3].std() > 0.01, part
print(json.dumps({"workdir": str(run.workdir), "parts": len(shape.textures)}))
"""


def _wheel(tmp: Path) -> Path:
    """The package built as a wheel from a copy of the tracked files (the checkout is not touched)."""
    source = tmp / "source"
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).write_bytes((ROOT / name).read_bytes())
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(tmp / "dist"), str(source)],
        check=True,
        capture_output=True,
        text=True,
    )
    (wheel,) = (tmp / "dist").glob("tmnet_jax-*.whl")
    return wheel


@pytest.mark.slow
def test_non_editable_install_runs_the_demo_outside_the_checkout(tmp_path):
    wheel = _wheel(tmp_path)
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    python = env_dir / "bin" / "python"
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", "--no-deps", "--no-index", str(wheel)], check=True)
    # the dependencies come from this test's environment, as a plain path: its .pth files (the editable
    # install of the checkout among them) are not processed, so only the wheel's tmnet_jax can be imported
    site = Path(
        subprocess.run(
            [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    )
    (site / "dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    work = tmp_path / "elsewhere"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")} | {"JAX_PLATFORMS": "cpu"}
    where = subprocess.run(
        [str(python), "-c", "import tmnet_jax; print(tmnet_jax.__file__)"],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert Path(where).is_relative_to(site) and not Path(where).is_relative_to(ROOT)
    shipped = subprocess.run(
        [str(python), "-c", SHIPPED_CHAIR], cwd=work, env=env, capture_output=True, text=True, timeout=600
    )
    assert shipped.returncode == 0, shipped.stderr[-3000:]
    report = json.loads(shipped.stdout.strip().splitlines()[-1])
    assert Path(report["workdir"]).is_relative_to(site) and report["parts"] >= 5
    flags = [a for kv in MICRO for a in ("--set", kv)]
    demo = subprocess.run(
        [
            str(env_dir / "bin" / "tmnet"),
            "demo",
            "--train",
            "--out",
            "demo",
            "--shapes",
            "13",
            "--generate",
            "2",
            "--views",
            "2",
            "--size",
            "48",
            "--quiet",
            *flags,
        ],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
        timeout=1500,
    )
    assert demo.returncode == 0, demo.stderr[-3000:]
    assert "gallery:" in demo.stdout
    out = work / "demo"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"] == "tiny"
    assert json.loads((out / "run" / "texture_vae" / "config.json").read_text())["name"] == "tiny"
    _check_demo(out, summary)
    info = subprocess.run(
        [
            str(env_dir / "bin" / "tmnet"),
            "train",
            "texture-vae",
            "--config",
            "chair",
            "--data",
            str(work / "demo" / "dataset"),
            "--workdir",
            str(work / "other"),
        ],
        cwd=work,
        env=env,
        capture_output=True,
        text=True,
    )
    # the packaged chair config is found (and refused for this 64-px data set with one line)
    assert info.returncode == 2 and "patches are 64 px but the config says l = 256" in info.stderr


def _check_demo(out: Path, summary: dict) -> None:
    """The demo's whole chain (synth, prepare, train all, generate, texture, guided texture, interpolate, eval,
    gallery) left every result and its gallery card (the real demo runs the same code at the tiny size)."""
    assert set(summary["seconds"]) == {"data", "training", "generate", "texture", "guided", "interpolate", "evaluate"}
    page = (out / "index.html").read_text()
    for name in summary["generated"] + summary["textured"]:
        assert name in page
    assert (out / "eval.json").exists() and (out / "generated" / summary["generated"][0] / "shape.glb").exists()
    assert len(summary["interpolated"]["steps"]) == 5 and (out / "interpolated" / "strip.png").exists()
    manifest = json.loads((out / "dataset" / "manifest.json").read_text())
    assert summary["textured_shape"] in manifest["splits"]["test"]
    assert summary["generated_holes"][manifest["seed_part"]]["of"] == 2
    # the held-out chair textured again from a render of another chair, shown in the gallery
    guided = summary["guided"]
    assert guided["shape"] == summary["textured_shape"] and guided["guide"] != guided["shape"]
    assert "guided/guide/masks.png" in page and len(list((out / "guided").glob("*/guide_view.png"))) == 4
    assert (out / "guided" / "guide" / "camera.json").exists()
    assert "image_guided" in json.loads((out / "eval.json").read_text())
