"""Where chunks run: in this process, or in worker processes (Dask plugs in the same way).

One process keeps one core busy (XLA's while loops run on one thread), and `pmap` /
`shard_map` over host devices fail inside lineax (REFERENCES.md), so the two cores are used
by worker processes, each taking whole chunks.
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import os
import queue
import signal
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol


class Executor(Protocol):
    """Runs `fn` over tasks and yields results as they complete (any order).

    `local(task)`: whether this process may solve `task` itself cheaply; an executor may
    use it while its workers start (`ProcessPool`) or ignore it.
    """

    def map_unordered(
        self, fn: Callable, tasks: Iterable, local: Callable[[Any], bool] | None = None
    ) -> Iterator[Any]: ...

    def close(self) -> None: ...

    def terminate(self) -> None: ...

    def describe(self) -> dict[str, Any]: ...


class InProcess:
    """Solve chunks one after another in this process (no start-up cost)."""

    def map_unordered(self, fn, tasks, local=None):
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
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"
WORKER_NICENESS = 5  # below the process that runs the sweep (see `ProcessPool`)


def worker_environment() -> dict[str, str]:
    """What a worker process needs in its environment before anything is imported there:
    one XLA thread, and equinox's runtime checks as NaN, so that a failure inside a
    member's solve becomes NaN and its status instead of an exception that takes the chunk
    down, and so that `compiled.py` can export the traced solve. Equinox reads EQX_ON_ERROR
    once, at import, and a spawned child imports it while unpickling its first function,
    before any initializer runs: hence the environment, not the initializer."""
    flags = os.environ.get("XLA_FLAGS", "").split()
    named = {flag.split("=")[0] for flag in flags}
    # Only flags not set already: the same flags in the same order give this process and
    # its workers the same keys in the persistent compilation cache.
    flags += [flag for flag in WORKER_XLA_FLAGS.split() if flag.split("=")[0] not in named]
    return {
        "XLA_FLAGS": " ".join(flags),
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
    os.nice(WORKER_NICENESS)
    from ..runtime import configure

    configure(cache_dir)


def _ready(fn: Callable) -> int:
    """A worker's first task, its process id: unpickling the argument `fn` has imported
    its module (JAX and the solver), so the worker is ready for real tasks."""
    del fn
    return os.getpid()


class ProcessPool:
    """`workers` processes solving whole chunks: spawned ones (JAX is not fork-safe) and,
    where it can, this one.

    A spawned worker takes 1-3 s to import JAX and load the compiled solve. Where
    `map_unordered`'s `local(task)` says so (the compiled solve is loaded or exported
    already, or compiling it here exports it for the workers too), this process is one of
    the `workers` and spawns one fewer:
    - a sweep of at most `SOLVE_HERE_MAX` chunks is solved here alone and no worker is
      started, since starting them costs more than they would save;
    - a larger one starts `workers - 1` processes, but gives them no chunk before this
      process has solved its first (on a cold cache: compiled and exported the solve once,
      instead of once per worker at the same time, which measured 2× slower on 2 cores);
      then this process takes the next chunk whenever it is free, as a worker does.
    Each spawned worker is fed at most `PREFETCH` chunks ahead, so none sits in a queue
    that a free process could take. With `helps=False` (or no `local`), this process only
    hands out chunks to `workers` spawned processes.
    """

    PREFETCH = 2
    SOLVE_HERE_MAX = 4

    def __init__(self, workers: int, cache_dir: str | None = None, *, helps: bool = True):
        self.workers = workers
        self.cache_dir = cache_dir
        self.helps = helps  # False: this process only hands out chunks
        self.solved_here = 0  # chunks this process solved itself
        self.spawned = 0
        self._pool = None  # started on first need

    def _start(self, processes: int):
        if self._pool is None:
            context = multiprocessing.get_context("spawn")
            with _environment(worker_environment()):  # inherited by the spawned children
                self._pool = context.Pool(processes, initializer=_init_worker,
                                          initargs=(self.cache_dir,))  # fmt: skip
            self.spawned = processes
        return self._pool

    def map_unordered(self, fn, tasks, local: Callable[[Any], bool] | None = None):
        todo = collections.deque(tasks)
        here = self.helps and local is not None and all(local(task) for task in todo)

        def solve_here():
            self.solved_here += 1
            return fn(todo.popleft())

        spawn = self.workers - 1 if here else self.workers
        if here and (len(todo) <= self.SOLVE_HERE_MAX or spawn == 0) and self._pool is None:
            while todo:
                yield solve_here()
            return
        pool = self._start(max(spawn, 1))
        events: queue.SimpleQueue = queue.SimpleQueue()  # (kind, value) from pool threads
        in_flight = 0

        def submit(count):
            nonlocal in_flight
            for _ in range(min(count, len(todo))):
                pool.apply_async(fn, (todo.popleft(),),
                                 callback=lambda r: events.put(("result", r)),
                                 error_callback=lambda e: events.put(("error", e)))  # fmt: skip
                in_flight += 1

        for _ in range(self.spawned):
            pool.apply_async(_ready, (fn,), callback=lambda r: events.put(("ready", r)),
                             error_callback=lambda e: events.put(("error", e)))  # fmt: skip
        if here and todo:
            yield solve_here()
        while todo or in_flight:
            if here and todo:  # this process is free: what the workers sent, then a chunk
                try:
                    kind, value = events.get_nowait()
                except queue.Empty:
                    yield solve_here()
                    continue
            else:
                kind, value = events.get()
            if kind == "error":
                raise value
            if kind == "ready":
                submit(self.PREFETCH)
            else:
                in_flight -= 1
                submit(1)
                yield value

    def close(self):
        # Every task has returned by now; what may still run is a worker starting up (a
        # sweep that this process finished alone), which need not be waited for.
        self.terminate()

    def terminate(self):
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()

    def describe(self):
        return {"kind": "process-pool", "workers": self.workers, "xla_flags": WORKER_XLA_FLAGS,
                "workers_started": self._pool is not None, "workers_spawned": self.spawned,
                "chunks_solved_in_parent": self.solved_here}  # fmt: skip


def make_executor(
    workers: int, cache_dir: str | None = None, scheduler: str | None = None
) -> Executor:
    """In-process (0 workers), a process pool, or a Dask cluster (`tcp://HOST:PORT`,
    `local:N`) when `scheduler` is given."""
    if scheduler is not None:
        from .dask_executor import DaskExecutor  # distributed costs ~1 s to import

        return DaskExecutor(scheduler, cache_dir=cache_dir)
    return InProcess() if workers == 0 else ProcessPool(workers, cache_dir)
