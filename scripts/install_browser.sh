#!/usr/bin/env bash
# Debian's Chromium for the browser test of `tmnet study`'s page (tests/test_study.py); nothing at run time
# needs it. Idempotent: does nothing when /usr/bin/chromium is there. Needs root (CI runs as root).
set -euo pipefail
if command -v chromium > /dev/null; then
  exit 0
fi
export DEBIAN_FRONTEND=noninteractive
apt-get install -y --no-install-recommends chromium > /dev/null 2>&1 || {
  apt-get update > /dev/null
  apt-get install -y --no-install-recommends chromium > /dev/null
}
chromium --version
