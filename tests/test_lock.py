"""requirements.lock: compiled from pyproject.toml's current dependencies, satisfying them, and installed.

`python3 run.py` installs the lock (pip --require-hashes); with TMNET_UNLOCKED=1 it installs from pyproject.toml's
ranges, and the last test, which compares the environment with the lock, is skipped.
"""

from __future__ import annotations

import importlib.util
import os
import re
import tomllib
from importlib import metadata
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

ROOT = Path(__file__).resolve().parents[1]


def _run_py():
    spec = importlib.util.spec_from_file_location("run_py", ROOT / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _pins() -> dict[str, str]:
    """{canonical name: version} of the lock's entries that apply to this interpreter and platform."""
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if not re.match(r"[A-Za-z0-9]", line):
            continue  # comments, hashes, "# via" lines
        requirement = Requirement(line.rstrip(" \\"))
        if requirement.marker is None or requirement.marker.evaluate():
            (spec,) = requirement.specifier
            assert spec.operator == "==", line
            pins[canonicalize_name(requirement.name)] = spec.version
    return pins


def test_the_lock_was_compiled_from_the_current_dependencies():
    assert _run_py().lock_is_current(), "pyproject.toml's dependencies changed: run scripts/lock_requirements.sh"


def test_every_dependency_is_pinned_within_its_range():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    pins = _pins()
    for text in project["dependencies"] + project["optional-dependencies"]["dev"]:
        requirement = Requirement(text)
        if requirement.marker is not None and not requirement.marker.evaluate():
            continue
        name = canonicalize_name(requirement.name)
        assert name in pins, f"{text}: not in requirements.lock"
        assert requirement.specifier.contains(pins[name], prereleases=True), f"{text}: locked at {pins[name]}"


@pytest.mark.skipif(os.environ.get("TMNET_UNLOCKED") == "1", reason="installed from pyproject.toml (TMNET_UNLOCKED=1)")
def test_the_environment_holds_exactly_the_locked_versions():
    installed = {canonicalize_name(d.metadata["Name"]): d.version for d in metadata.distributions()}
    wrong = {
        name: (version, installed.get(name)) for name, version in _pins().items() if installed.get(name) != version
    }
    assert not wrong, f"not at the locked version (locked, installed): {wrong}; `python3 run.py` reinstalls"
