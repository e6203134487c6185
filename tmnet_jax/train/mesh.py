"""Device mesh, shardings and multi-host start-up for data-parallel training.

Training uses one mesh axis, `data`, over every device of every process: the
batch is split on it, the train state is replicated. Multi-host runs call
`initialize_distributed()` first (see launch/README.md): it reads
TMNET_COORDINATOR, TMNET_NUM_PROCESSES and TMNET_PROCESS_ID, or, with none of
them set and TMNET_DISTRIBUTED=auto, lets JAX detect the cluster (SLURM, ...).
"""

from __future__ import annotations

import os

import jax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from tmnet_jax.errors import TmnetError

DATA_AXIS = "data"


def data_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh named `data` over the first `num_devices` devices (default: all, all processes)."""
    devices = jax.devices()
    n = len(devices) if num_devices is None else int(num_devices)
    if not 1 <= n <= len(devices):
        raise TmnetError(f"asked for {n} devices, {len(devices)} are available")
    if n < len(devices) and jax.process_count() > 1:
        raise TmnetError("a multi-process run uses every device; do not limit the device count")
    return jax.make_mesh((n,), (DATA_AXIS,), devices=devices[:n])


def batch_sharding(mesh: Mesh) -> NamedSharding:
    """Arrays split along their first (batch) axis over the data axis."""
    return NamedSharding(mesh, P(DATA_AXIS))


def replicated(mesh: Mesh) -> NamedSharding:
    """Arrays held whole on every device (the train state)."""
    return NamedSharding(mesh, P())


def check_batch_size(batch_size: int, mesh: Mesh, what: str = "batch_size") -> None:
    """TmnetError unless the global batch splits evenly over the mesh's devices."""
    n = mesh.devices.size
    if batch_size % n:
        raise TmnetError(f"{what} = {batch_size} does not split over {n} devices; use a multiple of {n}")


def initialize_distributed() -> bool:
    """Start multi-host JAX from the environment; True when this is a multi-process run.

    TMNET_COORDINATOR (host:port of process 0), TMNET_NUM_PROCESSES and TMNET_PROCESS_ID
    give the processes explicitly (what launch/local.sh sets); TMNET_DISTRIBUTED=auto
    lets `jax.distributed.initialize()` find them on a managed cluster. Call before any
    other JAX use. TMNET_CPU_DEVICES=N simulates N CPU devices in this process.
    """
    cpu_devices = os.environ.get("TMNET_CPU_DEVICES")
    if cpu_devices:
        jax.config.update("jax_num_cpu_devices", int(cpu_devices))
    coordinator = os.environ.get("TMNET_COORDINATOR")
    if coordinator:
        try:
            count, index = int(os.environ["TMNET_NUM_PROCESSES"]), int(os.environ["TMNET_PROCESS_ID"])
        except (KeyError, ValueError):
            raise TmnetError(
                "TMNET_COORDINATOR is set: TMNET_NUM_PROCESSES and TMNET_PROCESS_ID must be integers too"
            ) from None
        jax.distributed.initialize(coordinator_address=coordinator, num_processes=count, process_id=index)
        return count > 1
    if os.environ.get("TMNET_DISTRIBUTED") == "auto":
        jax.distributed.initialize()
        return jax.process_count() > 1
    return False
