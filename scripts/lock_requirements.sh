#!/usr/bin/env bash
# Refresh requirements.lock: every dependency of pyproject.toml (with the dev extra) at one exact version, with
# the sha256 of every file of it on PyPI, the same versions for every platform and Python >= 3.11 (uv's
# universal resolution, fewest versions). `python3 run.py` installs from it (pip --require-hashes).
# Run it after changing pyproject.toml's dependencies; tests/test_lock.py fails until you do. Needs the PyPI
# index; uv is installed into a temporary virtual environment and removed afterwards.
set -euo pipefail
cd "$(dirname "$0")/.."
tool="$(mktemp -d)"
trap 'rm -rf "$tool"' EXIT
python3 -m venv "$tool/venv"
"$tool/venv/bin/pip" install --quiet "uv>=0.9"
"$tool/venv/bin/uv" pip compile pyproject.toml --extra dev --generate-hashes --universal --fork-strategy fewest \
  --python-version 3.11 --custom-compile-command "scripts/lock_requirements.sh" --quiet -o "$tool/requirements.lock"
digest="$(python3 -c 'import run; print(run.locked_inputs_digest())')"
{
  echo "# pyproject-dependencies-sha256: ${digest}"
  cat "$tool/requirements.lock"
} > requirements.lock.tmp
mv requirements.lock.tmp requirements.lock
echo "requirements.lock: $(grep -cE '^[A-Za-z0-9]' requirements.lock) pinned packages"
