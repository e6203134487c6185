"""Every category through the whole pipeline at a micro size: synth -> prepare -> train all -> generate.

Tables run in test_end_to_end.py at more depth and chairs in test_install.py's `tmnet demo`; here cars (RGB
textures) and planes, three shapes each.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from tmnet_jax.cli import main
from tmnet_jax.data.dataset import Dataset
from tmnet_jax.data.prepare import PrepareConfig, prepare
from tmnet_jax.data.procedural.synth import synthesize
from tmnet_jax.geometry.baking import BakeConfig
from tmnet_jax.geometry.categories import get_category
from tmnet_jax.geometry.png import read_png_exact
from tmnet_jax.geometry.registration import RegistrationConfig

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("category", ["car", "plane"])
def test_a_category_trains_and_generates(category, micro_config_file, tmp_path):
    cat = get_category(category)
    synthesize(category, 3, 5, tmp_path / "raw")
    config = PrepareConfig(
        category, test_fraction=0.3, registration=RegistrationConfig(iterations=6), bake=BakeConfig(l=32)
    )
    prepare(tmp_path / "raw", tmp_path / "dataset", config)
    dataset = Dataset.open(tmp_path / "dataset")
    assert dataset.category == category and dataset.channels == cat.channels
    shape = dataset.shapes[0]
    assert dataset.atlas(shape, cat.seed).shape == (96, 128, cat.channels)
    run = tmp_path / "run"
    flags = ["--set", f"category={category}", "--set", f"texture_vae.channels={cat.channels}"]
    argv = ["train", "all", "--config", micro_config_file, "--data", dataset.root, "--workdir", run, "--quiet"]
    assert main([str(a) for a in argv + flags]) == 0
    out = tmp_path / "generated"
    assert main(["generate", "--workdir", str(run), "--num", "1", "--out", str(out), "--views", "2", "--size", "48",
                 "--quiet"]) == 0  # fmt: skip
    (folder,) = [p.parent for p in out.glob("*/shape.glb")]
    structure = json.loads((folder / "structure.json").read_text())
    parts = set(structure["transparent"])
    assert cat.seed in parts and parts <= set(cat.parts)
    seed_atlas = read_png_exact(folder / f"shape_{cat.seed}.png", cat.channels)  # RGB for cars, RGBA otherwise
    assert seed_atlas.shape == (96, 128, cat.channels) and np.ptp(seed_atlas[..., :3]) > 0
    scene = trimesh.load(folder / "shape.glb")
    modes = {g.visual.material.alphaMode for g in scene.geometry.values()}
    assert modes == ({"OPAQUE"} if cat.channels == 3 else {"MASK"})
    assert ("map_d" in (folder / "shape.mtl").read_text()) == (cat.channels == 4)
