"""Keeping the processes of a multi-process run in step before they talk through a collective.

XLA's CPU collectives (gloo) connect the processes the first time a program with a collective runs on a
set of devices, and that connection gives up after 30 s, a limit JAX offers no setting for. Processes
reach that point at different times for an ordinary reason: JAX's persistent compilation cache is
written by process 0 only, and on CPU its key holds the device ids, so process 0 loads compiled programs
from the cache while the others compile them (on a loaded 2-core machine, 5 s against 46 s for the
micro TextureVAE's initialisation). `wait_for_processes` is a barrier of JAX's coordination service,
which waits as long as it is told; `compile_for_collectives` compiles a step before that barrier, so
that the first collective starts with every process ready.
"""

from __future__ import annotations

import itertools
from typing import Any

import jax

# how long a process waits for the slowest one (compiling the largest step on a slow CPU takes minutes)
PROCESS_WAIT_SECONDS = 1800

_barriers = itertools.count()  # every process passes the same barriers in the same order


def wait_for_processes(name: str, timeout_s: int = PROCESS_WAIT_SECONDS) -> None:
    """Block until every process of the run reaches this barrier (`name` says which, in the error a timeout
    gives); returns at once in a single-process run."""
    if jax.process_count() == 1:
        return
    import orbax.checkpoint as ocp

    barrier = ocp.multihost.get_barrier_sync_fn()
    barrier(key=f"tmnet/{next(_barriers)}/{name}", timeout_ms=int(timeout_s * 1000))


def compile_for_collectives(step: Any, *args: Any, name: str) -> None:
    """In a multi-process run, compile the jitted `step` for `args` (jax.jit keeps the executable for the
    call that follows) and wait for the other processes to do the same; nothing in a single process."""
    if jax.process_count() == 1:
        return
    step.lower(*args).compile()
    wait_for_processes(name)
