#!/usr/bin/env python3
"""One-command set-up and run for tmnet-jax (standard library only).

    python3 run.py demo [ARGS...]   create .venv if needed, install, run `tmnet demo ARGS`
    python3 run.py test [ARGS...]   create .venv if needed, install, run `pytest ARGS`
    python3 run.py lint             create .venv if needed, install, run `ruff check` and `ruff format --check`

The virtual environment lives in `.venv/` next to this file (override with the
TMNET_VENV environment variable). It is re-installed whenever pyproject.toml changes.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = Path(os.environ.get("TMNET_VENV", ROOT / ".venv"))
STAMP = VENV / ".tmnet-installed"


def _venv_bin(name: str) -> Path:
    sub = "Scripts" if os.name == "nt" else "bin"
    return VENV / sub / name


def _pyproject_hash() -> str:
    return hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()


def ensure_environment() -> None:
    """Create the virtual environment and install the package with its dev extra."""
    if sys.version_info < (3, 11):
        sys.exit(f"tmnet-jax needs Python >= 3.11, this is {sys.version.split()[0]}")
    wanted = _pyproject_hash()
    if STAMP.exists() and STAMP.read_text().strip() == wanted:
        return
    if not _venv_bin("python").exists():
        print(f"[run.py] creating virtual environment in {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    python = str(_venv_bin("python"))
    print("[run.py] installing tmnet-jax and its dependencies (first run only)", flush=True)
    subprocess.run([python, "-m", "pip", "install", "--quiet", "--upgrade", "pip"], check=True)
    subprocess.run([python, "-m", "pip", "install", "--quiet", "-e", f"{ROOT}[dev]"], check=True)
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
        return checked or subprocess.run([ruff, "format", "--check", "."], cwd=ROOT).returncode
    else:
        cmd = [str(_venv_bin("python")), "-m", "pytest", *rest]
    return subprocess.run(cmd, cwd=ROOT).returncode


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
