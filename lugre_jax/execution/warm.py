"""The worker pool a process keeps between sweeps (the Python API's: `lugre_jax.run_sweep`),
so that a notebook's second sweep starts no process.

Its workers keep each compiled solve they have loaded (a session per `SessionSpec`,
`workers.worker_main`): a sweep of the same structure starts solving at once, and one of
another structure loads its solve in the same workers. The pool is checked before each
sweep: one whose worker died, or of another size, is replaced. It ends at interpreter exit
or on `close()` (`lugre_jax.close()`); the CLI's sweeps make a pool of their own and close
it at their end, as before.
"""

from __future__ import annotations

import atexit
import threading
from collections.abc import Iterable, Iterator
from typing import Any

from .executors import Segment
from .session import Rows, SessionSpec
from .workers import WorkerPool

_lock = threading.Lock()
_kept: WorkerPool | None = None
_lent = False  # a sweep is running on `_kept`


class Kept:
    """The kept pool as one sweep's executor. `close` (the sweep's end) leaves it running
    for the next sweep; `terminate` (a failed or interrupted solve) ends it, and the next
    sweep starts another. `reused`: whether the sweep found it started."""

    def __init__(self, pool: WorkerPool, reused: bool):
        self.pool, self.reused = pool, reused
        self._solving = False  # a `run` began and did not reach its end

    @property
    def first_dealt(self) -> float | None:
        return self.pool.first_dealt

    def run(self, spec: SessionSpec, segments: Iterable[Segment]) -> Iterator[Rows]:
        self._solving = True
        yield from self.pool.run(spec, segments)
        self._solving = False

    def close(self) -> None:
        _give_back(self.pool)

    def terminate(self) -> None:
        # Refused before its solve (a non-physical member, DIR in use), a sweep leaves the
        # workers as they were: only a solve cut short leaves them holding members.
        if self._solving:
            _end(self.pool)
        _give_back(self.pool)

    def describe(self) -> dict[str, Any]:
        return {**self.pool.describe(), "kept": True, "reused": self.reused}


def pool(workers: int, cache_dir: str | None = None,
         spec: SessionSpec | None = None) -> Kept | WorkerPool:  # fmt: skip
    """The kept pool of `workers` workers for one sweep (given `spec`, new workers load its
    solve at once). A second sweep while one runs on it (another thread) gets a pool of
    its own, which the sweep closes at its end."""
    global _kept, _lent
    with _lock:
        if _lent:
            return WorkerPool(workers, cache_dir, spec=spec)
        reused = (_kept is not None and _kept.size == workers and _kept.cache_dir == cache_dir
                  and _kept.deaths == 0 and _kept.alive())  # fmt: skip
        if not reused:
            old, _kept = _kept, None
            if old is not None:
                old.terminate()  # idle, or a worker died: nothing of it to wait for
            _kept = WorkerPool(workers, cache_dir, spec=spec)
        _lent = True
        return Kept(_kept, reused)


def _give_back(kept: WorkerPool) -> None:
    global _lent
    with _lock:
        if kept is _kept:
            _lent = False


def _end(kept: WorkerPool) -> None:
    global _kept, _lent
    with _lock:
        if kept is _kept:
            _kept, _lent = None, False
    kept.terminate()


def close() -> None:
    """End the kept worker pool, if there is one (its workers exit); the next sweep of the
    Python API starts another. Called at interpreter exit."""
    global _kept, _lent
    with _lock:
        kept, _kept, _lent = _kept, None, False
    if kept is not None:
        kept.close()


atexit.register(close)
