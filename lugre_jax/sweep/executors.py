"""Where chunks run: in this process, or in worker processes (Dask plugs in the same way).

One process keeps one core busy (XLA's while loops run on one thread), and `pmap` /
`shard_map` over host devices fail inside lineax (REFERENCES.md), so the two cores are used
by worker processes, each taking whole chunks.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol


class Executor(Protocol):
    """Runs `fn` over tasks and yields results as they complete (any order)."""

    def map_unordered(self, fn: Callable, tasks: Iterable) -> Iterator[Any]: ...

    def close(self) -> None: ...

    def terminate(self) -> None: ...

    def describe(self) -> dict[str, Any]: ...


class InProcess:
    """Solve chunks one after another in this process (no start-up cost)."""

    def map_unordered(self, fn, tasks):
        for task in tasks:
            yield fn(task)

    def close(self):
        pass

    def terminate(self):
        pass

    def describe(self):
        return {"kind": "in-process", "workers": 1}


# One XLA thread per worker: the solve is a sequential while loop, and two workers on two
# cores would otherwise contend for each other's thread pools.
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def worker_environment() -> dict[str, str]:
    """What a worker process needs in its environment before anything is imported there:
    one XLA thread, and equinox's runtime checks as NaN, so that a failure inside a
    member's solve becomes NaN and its status instead of an exception that takes the chunk
    down, and so that `compiled.py` can export the traced solve. Equinox reads EQX_ON_ERROR
    once, at import, and a spawned child imports it while unpickling its first function,
    before any initializer runs: hence the environment, not the initializer."""
    return {
        "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " " + WORKER_XLA_FLAGS).strip(),
        "EQX_ON_ERROR": os.environ.get("EQX_ON_ERROR", "nan"),
    }


@contextlib.contextmanager
def _environment(values: dict[str, str]):
    saved = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def _init_worker(cache_dir: str | None) -> None:
    # The parent handles Ctrl-C and terminates the pool; workers must not die half-way
    # through writing a result back.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from ..runtime import configure

    configure(cache_dir)


class ProcessPool:
    """`workers` spawned processes (JAX is not fork-safe), each solving whole chunks."""

    def __init__(self, workers: int, cache_dir: str | None = None):
        self.workers = workers
        context = multiprocessing.get_context("spawn")
        with _environment(worker_environment()):  # inherited by the spawned children
            self._pool = context.Pool(workers, initializer=_init_worker, initargs=(cache_dir,))

    def map_unordered(self, fn, tasks):
        yield from self._pool.imap_unordered(fn, tasks)

    def close(self):
        self._pool.close()
        self._pool.join()

    def terminate(self):
        self._pool.terminate()
        self._pool.join()

    def describe(self):
        return {"kind": "process-pool", "workers": self.workers, "xla_flags": WORKER_XLA_FLAGS}


def make_executor(
    workers: int, cache_dir: str | None = None, scheduler: str | None = None
) -> Executor:
    """In-process (0 workers), a process pool, or a Dask cluster (`tcp://HOST:PORT`,
    `local:N`) when `scheduler` is given."""
    if scheduler is not None:
        from .dask_executor import DaskExecutor  # distributed costs ~1 s to import

        return DaskExecutor(scheduler, cache_dir=cache_dir)
    return InProcess() if workers == 0 else ProcessPool(workers, cache_dir)
