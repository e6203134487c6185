"""Headless Chromium for the tests of pages tmnet writes (the study page, the galleries' 3-D viewer).

CI installs Debian's chromium (scripts/install_browser.sh) and sets TMNET_REQUIRE_BROWSER=1, so that a missing
browser fails there; elsewhere the browser tests skip with that message. WebGL runs on SwiftShader (software).
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
REQUIRE_BROWSER = os.environ.get("TMNET_REQUIRE_BROWSER") == "1"
FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--run-all-compositor-stages-before-draw",
)


def need_chromium() -> str:
    """The chromium executable; fails (CI) or skips the test when there is none."""
    if CHROMIUM is None:
        if REQUIRE_BROWSER:
            pytest.fail("TMNET_REQUIRE_BROWSER=1 but no chromium on PATH")
        pytest.skip("no chromium on PATH (scripts/install_browser.sh installs it)")
    return CHROMIUM


def run_chromium(url: str, profile: Path, *action: str, budget_ms: int = 60000) -> subprocess.CompletedProcess:
    """Chromium on `url` with a fresh profile folder, `action` (--dump-dom, --screenshot=PATH, ...) after
    `budget_ms` of virtual time (the page's timers run; nothing waits in real time once it is idle)."""
    command = [need_chromium(), *FLAGS, f"--user-data-dir={profile}", f"--virtual-time-budget={budget_ms}", *action]
    # software WebGL next to another test worker on 2 cores: one viewer screenshot took over 180 s of wall time
    return subprocess.run([*command, url], capture_output=True, text=True, timeout=420)


def dump_dom(url: str, profile: Path, budget_ms: int = 60000) -> str:
    """The page's DOM after `budget_ms` of virtual time."""
    return run_chromium(url, profile, "--dump-dom", budget_ms=budget_ms).stdout


def screenshot(url: str, path: Path, profile: Path, size: tuple[int, int] = (400, 400)) -> Path:
    """A PNG screenshot of the page at `size` (width, height) pixels."""
    done = run_chromium(url, profile, f"--window-size={size[0]},{size[1]}", f"--screenshot={path}")
    assert path.is_file(), done.stderr[-2000:]
    return path
