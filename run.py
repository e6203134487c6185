#!/usr/bin/env python3
"""One-command set-up and run for tmnet-jax (standard library only).

    python3 run.py demo [ARGS...]   create .venv if needed, install, run `tmnet demo ARGS`
    python3 run.py test [ARGS...]   create .venv if needed, install, run `pytest ARGS`
    python3 run.py lint             create .venv if needed, install, run `ruff check`, `ruff format --check`
                                    and `mypy` on tmnet_jax/{models,runs,inference,sampling}

The virtual environment lives in `.venv/` next to this file (override with the
TMNET_VENV environment variable). It is re-installed whenever pyproject.toml or requirements.lock
changes. The dependencies are installed at the exact versions and hashes of requirements.lock
(`pip install --require-hashes`); TMNET_UNLOCKED=1 installs from pyproject.toml's ranges instead.
scripts/lock_requirements.sh refreshes the lock after a change of the dependencies.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tomllib
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("TMNET_VENV", ROOT / ".venv"))
STAMP = VENV / ".tmnet-installed"
LOCK = ROOT / "requirements.lock"
LOCK_DIGEST = "# pyproject-dependencies-sha256: "  # the lock's record of what it was compiled from
# what `lint` type-checks (pyproject.toml's [tool.mypy] has the settings)
MYPY_PACKAGES = ("tmnet_jax/models", "tmnet_jax/runs", "tmnet_jax/inference", "tmnet_jax/sampling")


def _venv_bin(name: str) -> Path:
    sub = "Scripts" if os.name == "nt" else "bin"
    return VENV / sub / name


def locked_inputs_digest() -> str:
    """sha256 of what requirements.lock is compiled from: pyproject.toml's requires-python, dependencies and dev
    extra (formatting and every other field of the file left out)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    inputs = [project.get("requires-python"), project["dependencies"], project["optional-dependencies"]["dev"]]
    return hashlib.sha256(json.dumps(inputs).encode()).hexdigest()


def lock_is_current() -> bool:
    """Whether requirements.lock records the digest of pyproject.toml's current dependencies."""
    return any(line == LOCK_DIGEST + locked_inputs_digest() for line in LOCK.read_text().splitlines())


def _install_hash(locked: bool) -> str:
    files = [ROOT / "pyproject.toml"] + ([LOCK] if locked else [])
    return hashlib.sha256(b"".join(f.read_bytes() for f in files) + str(locked).encode()).hexdigest()


def ensure_environment() -> None:
    """Create the virtual environment and install the package with its dev extra: the dependencies at the
    versions of requirements.lock (or, with TMNET_UNLOCKED=1, of pyproject.toml's ranges)."""
    if sys.version_info < (3, 11):
        sys.exit(f"tmnet-jax needs Python >= 3.11, this is {sys.version.split()[0]}")
    locked = os.environ.get("TMNET_UNLOCKED") != "1"
    if locked and not lock_is_current():
        sys.exit(
            f"[run.py] {LOCK.name} was compiled from other dependencies than pyproject.toml's: run "
            "scripts/lock_requirements.sh to refresh it (or TMNET_UNLOCKED=1 to install from pyproject.toml)"
        )
    wanted = _install_hash(locked)
    if STAMP.exists() and STAMP.read_text().strip() == wanted:
        return
    if not _venv_bin("python").exists():
        print(f"[run.py] creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    python = str(_venv_bin("python"))
    pip = [python, "-m", "pip", "install", "--quiet"]
    print(f"[run.py] installing tmnet-jax and its dependencies ({'locked' if locked else 'unlocked'})", flush=True)
    subprocess.run([*pip, "--upgrade", "pip"], check=True)
    if locked:
        subprocess.run([*pip, "--require-hashes", "-r", str(LOCK)], check=True)
        subprocess.run([*pip, "--no-deps", "-e", str(ROOT)], check=True)
    else:
        subprocess.run([*pip, "-e", f"{ROOT}[dev]"], check=True)
    STAMP.write_text(wanted + "\n")


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "lint"}:
        print(__doc__)
        return 2
    ensure_environment()
    command, rest = argv[0], argv[1:]
    if command == "demo":
        cmd = [str(_venv_bin("tmnet")), "demo", *rest]
    elif command == "lint":
        ruff = str(_venv_bin("ruff"))
        checked = subprocess.run([ruff, "check", ".", *rest], cwd=ROOT).returncode
        checked = checked or subprocess.run([ruff, "format", "--check", "."], cwd=ROOT).returncode
        return checked or subprocess.run([str(_venv_bin("mypy")), *MYPY_PACKAGES], cwd=ROOT).returncode
    else:
        cmd = [str(_venv_bin("python")), "-m", "pytest", *rest]
    return subprocess.run(cmd, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
