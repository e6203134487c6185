"""Run a function over many items in worker processes, where a worker that dies (kill -9, out of memory, a
crash in native code) costs only the item it held: that item is reported failed, a fresh worker takes its
place and the batch goes on. (concurrent.futures marks the whole pool broken instead.)

Each worker has its own pipe to the parent, so a killed worker can never leave a shared queue's lock held.
"""

from __future__ import annotations

import os
import signal
from contextlib import contextmanager
from multiprocessing import get_context
from multiprocessing.connection import wait
from typing import Any, Callable, Iterator

# one BLAS / OpenMP thread per worker: the parallelism is the processes
_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _worker(conn, fn: Callable) -> None:
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        index, args = task
        try:
            conn.send((index, fn(*args), None))
        except Exception as exc:  # reported for this item; the worker goes on with the next
            conn.send((index, None, f"{type(exc).__name__}: {exc}"))


def _death(exitcode: int | None) -> str:
    if exitcode is not None and exitcode < 0:
        try:
            return f"worker process killed by {signal.Signals(-exitcode).name}"
        except ValueError:
            pass
    return f"worker process exited with status {exitcode}"


@contextmanager
def _single_threaded_children():
    saved = {k: os.environ.get(k) for k in _THREAD_VARIABLES}
    os.environ.update({k: "1" for k in _THREAD_VARIABLES})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def process_map(fn: Callable, tasks: list[tuple], workers: int) -> Iterator[tuple[int, Any, str | None]]:
    """Yield (task index, fn(*task) or None, failure reason or None) as tasks finish, in `workers` spawned
    processes. `fn` must be importable (a module-level function). An exception in fn is that task's reason;
    a worker that dies gives its task the reason "worker process killed by SIGKILL" (or its exit status)."""
    ctx = get_context("spawn")
    pending = list(enumerate(tasks))[::-1]  # popped from the end: first task first
    idle, busy = [], {}  # busy: connection -> (process, task index)
    procs = {}

    def start() -> None:
        parent, child = ctx.Pipe()
        with _single_threaded_children():
            proc = ctx.Process(target=_worker, args=(child, fn), daemon=True)
            proc.start()
        child.close()
        procs[parent] = proc
        idle.append(parent)

    for _ in range(min(workers, len(tasks))):
        start()
    remaining = len(tasks)
    try:
        while remaining:
            while idle and pending:
                conn = idle.pop()
                try:
                    conn.send(pending[-1])
                except OSError:  # died while idle: replace it, the task stays pending
                    procs.pop(conn).join()
                    conn.close()
                    start()
                    continue
                busy[conn] = pending.pop()[0]
            sentinels = {procs[c].sentinel: c for c in busy}
            for ready in wait(list(busy) + list(sentinels)):
                conn = sentinels.get(ready, ready)
                if conn not in busy:
                    continue  # handled through its other handle in this round
                try:
                    index, result, reason = conn.recv() if conn.poll() else (None, None, None)
                except (EOFError, OSError):
                    index = None
                if index is None:  # the worker died holding its task
                    proc = procs.pop(conn)
                    proc.join()
                    index = busy.pop(conn)
                    conn.close()
                    remaining -= 1
                    yield index, None, _death(proc.exitcode)
                    if pending:
                        start()
                    continue
                del busy[conn]
                idle.append(conn)
                remaining -= 1
                yield index, result, reason
    finally:
        for conn in procs:
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for proc in procs.values():
            proc.join(timeout=5)
            if proc.is_alive():
                proc.kill()
                proc.join()
