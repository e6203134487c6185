"""Runs shipped inside the package (model items only, `tmnet_jax.runs.export`), opened by name.

`demo-chair`: 200 procedural chairs at l = 64, the `demo_chair` config (its provenance.json records the
commands, data seed, commit, wall times and evaluation). A name is looked up only when no folder of that
name exists where it is given, so a local folder called demo-chair still wins.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED_RUNS = {"demo-chair": "demo_chair"}  # name -> folder under tmnet_jax/shipped/


def shipped_run(name: str) -> Path | None:
    """The packaged folder of a shipped run's name, None when no run of that name is shipped (or when the
    installed package lacks its files)."""
    folder = SHIPPED_RUNS.get(str(name))
    if folder is None:
        return None
    path = Path(str(resources.files("tmnet_jax") / "shipped" / folder))
    return path if path.is_dir() else None


def resolve_run(workdir: str | Path) -> Path:
    """workdir as a Path, or the shipped run it names when no such file or folder exists."""
    path = Path(workdir)
    if path.exists():
        return path
    return shipped_run(str(workdir)) or path
