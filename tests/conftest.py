"""Shared fixtures: analytic registration targets and their registrations (computed once),
a small prepared data set, the micro run config; and 4 simulated CPU devices for the multi-device tests."""

from __future__ import annotations

import os
import tempfile

from tmnet_jax import program_cache
from tmnet_jax.compile_cache import configure_compile_cache  # imports no JAX

# XLA's compilations dominate the micro-size tests, and many tests (and the processes they start, which
# inherit the environment) compile the same functions: share them through JAX's persistent compilation
# cache (the tmnet command's, tmnet_jax.compile_cache), in one folder per user that later runs reuse.
configure_compile_cache(
    os.environ.get("JAX_COMPILATION_CACHE_DIR") or os.path.join(tempfile.gettempdir(), f"tmnet-jax-xla-{os.getuid()}")
)
# but traced programs are not kept for the tests' own calls (each first one would be exported as well): the
# tests that check keeping them configure a folder of their own, and `tmnet` processes keep theirs
program_cache.configure(None)

import jax  # noqa: E402

jax.config.update("jax_num_cpu_devices", 4)  # before any JAX computation creates the backend

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from tmnet_jax.geometry import primitives as P  # noqa: E402
from tmnet_jax.geometry.box import template_box  # noqa: E402
from tmnet_jax.geometry.mesh_io import validate_mesh  # noqa: E402
from tmnet_jax.geometry.registration import register_to_mesh  # noqa: E402

# the unit tier (`-m unit`, under 90 s): these modules' fast tests build no data set, train nothing and spawn
# nothing; the inner loop of a change runs them first
UNIT_MODULES = {
    "test_abstract_model", "test_assembly", "test_box", "test_cameras", "test_categories", "test_compile_cache",
    "test_config", "test_distributions", "test_dropout", "test_holes", "test_image_metrics", "test_layers",
    "test_lock", "test_materials", "test_mesh_io", "test_metrics", "test_program_cache", "test_progress",
    "test_structure",
}  # fmt: skip


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rsplit(".", 1)[-1] in UNIT_MODULES and not item.get_closest_marker("slow"):
            item.add_marker(pytest.mark.unit)


def _place(mesh, scale, offset, rotation_deg=0.0):
    """Scale about the origin, rotate about y, then move: an off-axis, resized copy."""
    a = np.deg2rad(rotation_deg)
    rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    return validate_mesh((mesh.vertices * scale) @ rot.T + np.asarray(offset), mesh.faces, mesh.source)


# (name, mesh, [(scale, offset, rotation about y in degrees)]): each analytic target
# at several sizes, off-origin positions and orientations.
TARGETS = [
    (
        "tapered_bent_box",
        P.tapered_bent_box(),
        [(1.0, (0, 0, 0), 0), (0.05, (2.0, -1.0, 0.5), 0), (30.0, (-40.0, 10.0, 25.0), 30)],
    ),
    ("cylinder", P.cylinder(), [(1.0, (0, 0, 0), 0), (0.2, (0.7, 0.3, -1.2), 0), (12.0, (5.0, 5.0, 5.0), 45)]),
    ("curved_slab", P.curved_slab(), [(1.0, (0, 0, 0), 0), (0.3, (-1.0, 2.0, 0.0), 0), (8.0, (3.0, -6.0, 9.0), 25)]),
    ("thick_ring", P.thick_ring(), [(1.0, (0, 0, 0), 0), (0.1, (1.5, 0.2, -0.3), 0), (20.0, (-7.0, 3.0, 11.0), 40)]),
]


@pytest.fixture(scope="session")
def chair_box():
    return template_box("chair")


@pytest.fixture(scope="session")
def registered_targets(chair_box):
    """[(label, target Mesh, registered vertices (2168, 3))] for every target placement."""
    out = []
    for name, mesh, placements in TARGETS:
        for scale, offset, degrees in placements:
            target = _place(mesh, scale, offset, rotation_deg=degrees)
            out.append((f"{name}@x{scale},{degrees}deg", target, register_to_mesh(target, chair_box).vertices))
    return out


@pytest.fixture(scope="session")
def prepared_tables(tmp_path_factory):
    """A prepared data set of 6 procedural tables at l = 32 (fast settings)."""
    from tmnet_jax.data.dataset import Dataset
    from tmnet_jax.data.prepare import PrepareConfig, prepare
    from tmnet_jax.data.procedural.synth import synthesize
    from tmnet_jax.geometry.baking import BakeConfig
    from tmnet_jax.geometry.registration import RegistrationConfig

    root = tmp_path_factory.mktemp("prepared")
    synthesize("table", 6, 21, root / "raw")
    config = PrepareConfig(
        "table", test_fraction=0.2, registration=RegistrationConfig(iterations=8), bake=BakeConfig(l=32)
    )
    prepare(root / "raw", root / "dataset", config)
    return Dataset.open(root / "dataset")


@pytest.fixture(scope="session")
def micro_config_file() -> Path:
    """tests/micro_config.py, the micro run config as a config file (for --config)."""
    return Path(__file__).resolve().parent / "micro_config.py"


@pytest.fixture(scope="session")
def encoded_tables_run(prepared_tables, tmp_path_factory):
    """A micro run on `prepared_tables` with a TextureVAE (2 steps) and encoded index maps (copy what you need:
    tests that train priors do so in their own folders or in test_prior_stage's module)."""
    from micro_config import micro

    from tmnet_jax.train.encode import encode_dataset
    from tmnet_jax.train.texture_vae import train_texture_vae

    run = tmp_path_factory.mktemp("encoded_tables")
    config = micro("texture_train.steps=2", "texture_train.checkpoint_every=2", "texture_train.log_every=10")
    train_texture_vae(config, prepared_tables, run, progress=False)
    encode_dataset(run, prepared_tables, progress=False)
    return run
