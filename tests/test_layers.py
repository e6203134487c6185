"""The house rule, checked on the source: lower layers never import higher ones, and inference never
imports the training code (every import statement counts, including those inside functions)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "tmnet_jax"

# geometry -> data | models -> runs (and the packaged configs) -> train | sampling -> inference -> eval -> pipeline
# -> cli; data and models know nothing of each other, nor do train and sampling
LAYERS = {
    "compile_cache": 0,
    "program_cache": 0,
    "errors": 0,
    "fileio": 0,
    "progress": 0,
    "resume": 0,
    "workers": 0,
    "geometry": 1,
    "data": 2,
    "models": 2,
    "runs": 4,
    "configs": 4,
    "shipped": 4,  # data only: the shipped runs' files (tmnet_jax/runs/shipped.py opens them)
    "train": 5,
    "sampling": 5,
    "inference": 6,
    "eval": 7,
    "pipeline": 8,
    "cli": 9,
}
SIBLINGS = [{"train", "sampling"}, {"data", "models"}]  # layers that must not import each other
# the only modules outside train/ that may import it: the stage table and the training commands
TRAIN_USERS = {"pipeline/stages.py", "cli/train.py"}


def _top(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "tmnet_jax" and len(parts) > 1 else None


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_lower_layers_never_import_higher_ones():
    bad = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE)
        own = rel.parts[0].removesuffix(".py")
        if own == "__init__":
            continue
        for module in _imports(path):
            other = _top(module)
            if other is None or other == own:
                continue
            if LAYERS[other] > LAYERS[own] or {own, other} in SIBLINGS:
                bad.append(f"{rel} imports {module}")
            if other == "train" and rel.as_posix() not in TRAIN_USERS:
                bad.append(f"{rel} imports {module} (only {', '.join(sorted(TRAIN_USERS))} may)")
    assert bad == []


def test_every_module_is_in_a_layer():
    tops = {
        p.relative_to(PACKAGE).parts[0].removesuffix(".py")
        for p in PACKAGE.glob("*")
        if p.suffix == ".py" or p.is_dir()
    }
    assert tops - {"__init__", "__pycache__"} <= set(LAYERS)


def test_no_module_of_the_cli_is_over_300_lines():
    lengths = {p.name: len(p.read_text().splitlines()) for p in (PACKAGE / "cli").glob("*.py")}
    assert max(lengths.values()) <= 300, lengths
