"""Where `tmnet` keeps compiled programs (`tmnet_jax.compile_cache`). That a second process reuses them is
tested on a trained run in test_end_to_end (`test_textured_generation_in_a_fresh_process_reproduces_a_sample`)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tmnet_jax.compile_cache import configure_compile_cache, default_cache_dir, resolve_cache_dir


@pytest.fixture
def clean_env(monkeypatch, tmp_path):
    for name in ("TMNET_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache-home"))
    return monkeypatch


def test_the_flag_then_tmnet_env_then_jax_env_then_the_user_cache(clean_env, tmp_path):
    assert default_cache_dir() == tmp_path / "cache-home" / "tmnet-jax" / "xla"
    assert resolve_cache_dir(None) == default_cache_dir()
    clean_env.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))
    assert resolve_cache_dir(None) is None  # JAX's own setting is left to JAX
    clean_env.setenv("TMNET_COMPILE_CACHE", str(tmp_path / "env"))
    assert resolve_cache_dir(None) == tmp_path / "env"
    assert resolve_cache_dir(str(tmp_path / "flag")) == tmp_path / "flag"
    assert resolve_cache_dir("off") is None and resolve_cache_dir("OFF") is None
    clean_env.setenv("TMNET_COMPILE_CACHE", "off")
    assert resolve_cache_dir(None) is None and resolve_cache_dir(str(tmp_path / "flag")) == tmp_path / "flag"


def test_a_folder_that_cannot_be_made_is_one_warning(clean_env, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    with pytest.warns(UserWarning, match="cannot hold the compilation cache"):
        assert configure_compile_cache(str(blocker / "xla")) is None


def _fresh(*args: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    """`tmnet ARGS` in a fresh process (JAX not imported yet when the cache is configured)."""
    code = "import sys; from tmnet_jax.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True)


def _report(folder: str) -> str:
    """A command line that prints JAX's cache folder once it is imported, after tmnet configured it."""
    return (
        "import sys, json; from tmnet_jax.compile_cache import configure_compile_cache; "
        f"configure_compile_cache({folder!r}); import jax; "
        "print(json.dumps([jax.config.jax_compilation_cache_dir, jax.config.jax_compilation_cache_max_size]))"
    )


def test_jax_imported_afterwards_uses_the_folder_and_off_turns_it_off(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("TMNET_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR")}
    folder = tmp_path / "xla"
    out = subprocess.run([sys.executable, "-c", _report(str(folder))], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == f'["{folder}", {4 << 30}]' and folder.is_dir()
    env["JAX_COMPILATION_CACHE_DIR"] = str(tmp_path / "jax")
    out = subprocess.run([sys.executable, "-c", _report("off")], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().startswith("[null,")
    # through the command: the folder is made before the command runs; off makes none, not even the default
    env = {k: v for k, v in env.items() if k != "JAX_COMPILATION_CACHE_DIR"} | {
        "XDG_CACHE_HOME": str(tmp_path / "home")
    }
    assert _fresh("--compile-cache", str(tmp_path / "given"), "categories", env=env).returncode == 0
    assert (tmp_path / "given").is_dir()
    assert _fresh("--compile-cache", "off", "categories", env=env).returncode == 0
    assert not (tmp_path / "home").exists()
    assert _fresh("categories", env=env).returncode == 0 and (tmp_path / "home" / "tmnet-jax" / "xla").is_dir()
