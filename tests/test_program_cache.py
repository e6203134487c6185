"""`program_cache.run_program`: a traced program kept on disk is read back instead of traced again, gives what
plain jit gives, and a damaged entry is traced again and replaced."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tmnet_jax import program_cache

TRACES = []


def scaled_sum(scale, x, extra):
    TRACES.append(scale)
    out = {"sum": (x * scale).sum(axis=-1), "none": None}
    return out, [jax.random.uniform(extra["key"], (2,)), extra["y"] + 1]


def args(n=3):
    return (jnp.arange(n * 2.0).reshape(2, n), {"key": jax.random.key(1), "y": jnp.ones(4, jnp.int32)})


def same(a, b):
    jax.tree.map(np.testing.assert_array_equal, a, b)


@pytest.fixture
def folder(tmp_path):
    program_cache.configure(tmp_path / "programs")
    yield tmp_path / "programs"
    program_cache.configure(None)


def test_off_is_plain_jit(tmp_path):
    program_cache.configure(None)
    same(program_cache.run_program(scaled_sum, 2.0, args()), jax.jit(scaled_sum, static_argnums=0)(2.0, *args()))
    assert not (tmp_path / "programs").exists()


def test_a_second_process_reads_the_program_back(folder):
    expected = jax.jit(scaled_sum, static_argnums=0)(3.0, *args())
    TRACES.clear()
    same(program_cache.run_program(scaled_sum, 3.0, args()), expected)
    entries = sorted(folder.glob("*.jaxexport"))
    assert len(entries) == 1 and TRACES == [3.0]
    program_cache.configure(folder)  # what a new process starts with: nothing loaded
    same(program_cache.run_program(scaled_sum, 3.0, args()), expected)
    assert TRACES == [3.0]  # not traced again
    # another static value or other shapes: programs of their own
    program_cache.run_program(scaled_sum, 4.0, args())
    program_cache.run_program(scaled_sum, 3.0, args(5))
    assert len(list(folder.glob("*.jaxexport"))) == 3 and TRACES == [3.0, 4.0, 3.0]


def test_a_damaged_entry_is_traced_again_and_replaced(folder):
    expected = program_cache.run_program(scaled_sum, 5.0, args())
    (entry,) = folder.glob("*.jaxexport")
    entry.write_bytes(b"not a program")
    program_cache.configure(folder)
    TRACES.clear()
    with pytest.warns(UserWarning, match="unreadable traced program"):
        same(program_cache.run_program(scaled_sum, 5.0, args()), expected)
    assert TRACES == [5.0] and entry.read_bytes() != b"not a program"


def test_keys_ignore_function_addresses_but_not_names():
    def f():
        return 1

    def g():
        return 2

    assert "0x" not in program_cache.describe((f, 1)) and "function" in program_cache.describe(f)
    assert program_cache.describe(f) != program_cache.describe(g)
    assert len(program_cache.source_digest()) == 64
