#!/usr/bin/env python3
"""Run a tmnet command as N cooperating JAX processes on this machine (127.0.0.1).

    python launch/local.py --processes 2 --cpu-devices 2 -- \
        tmnet train texture-vae --config tiny --data DATASET --workdir RUN

Each process gets TMNET_COORDINATOR (127.0.0.1 and a free port), TMNET_NUM_PROCESSES
and TMNET_PROCESS_ID, which `tmnet train` passes to jax.distributed.initialize;
--cpu-devices N simulates N CPU devices per process (TMNET_CPU_DEVICES), so
2 x 2 gives a 4-device data mesh. Output lines are prefixed with [pK]. If one
process fails, the others are stopped (SIGTERM, then SIGKILL after GRACE_SECONDS) and the exit status is
the first failure's.
Standard library only.
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

# how long the other processes have to stop after SIGTERM once one has failed, before SIGKILL
GRACE_SECONDS = 10


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _relay(stream, prefix: str) -> None:
    for line in iter(stream.readline, b""):
        sys.stdout.write(f"{prefix} {line.decode(errors='replace')}")
        sys.stdout.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=2, help="number of processes (default 2)")
    parser.add_argument(
        "--cpu-devices", type=int, default=0, help="simulated CPU devices per process (0: real devices)"
    )
    parser.add_argument("--port", type=int, default=0, help="coordinator port (default: a free one)")
    parser.add_argument(
        "command", nargs=argparse.REMAINDER, help="-- then the command, e.g. tmnet train texture-vae ..."
    )
    args = parser.parse_args(argv)
    command = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not command:
        parser.error("give the command after --")
    if shutil.which(command[0]) is None and not os.path.exists(command[0]):
        parser.error(f"{command[0]}: command not found (activate the virtual environment, or give its path)")
    port = args.port or _free_port()
    procs, relays = [], []
    for index in range(args.processes):
        env = dict(
            os.environ,
            TMNET_COORDINATOR=f"127.0.0.1:{port}",
            TMNET_NUM_PROCESSES=str(args.processes),
            TMNET_PROCESS_ID=str(index),
        )
        if args.cpu_devices:
            env.update(TMNET_CPU_DEVICES=str(args.cpu_devices), JAX_PLATFORMS="cpu")
        proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        thread = threading.Thread(target=_relay, args=(proc.stdout, f"[p{index}]"), daemon=True)
        thread.start()
        procs.append(proc)
        relays.append(thread)
    status, kill_at = 0, None
    try:
        remaining = list(procs)
        while remaining:
            time.sleep(0.05)  # short: when one process fails, the others soon fail too, and the first failure counts
            for proc in list(remaining):
                code = proc.poll()
                if code is None:
                    continue
                remaining.remove(proc)
                if code != 0 and status == 0:
                    status, kill_at = code, time.monotonic() + GRACE_SECONDS
                    for other in remaining:  # a lone process would wait for its peers forever
                        other.send_signal(signal.SIGTERM)
            if kill_at is not None and time.monotonic() > kill_at:
                for other in remaining:  # JAX takes SIGTERM for a pre-emption notice and goes on waiting
                    other.kill()
    except KeyboardInterrupt:
        for proc in procs:
            proc.send_signal(signal.SIGINT)
        for proc in procs:
            proc.wait()
        status = 130
    for thread in relays:
        thread.join(timeout=5)
    return status


if __name__ == "__main__":
    sys.exit(main())
