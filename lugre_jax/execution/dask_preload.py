"""A Dask worker preload that sets a worker up to solve lugre-jax sweeps:

    dask worker tcp://SCHEDULER:8786 --nthreads 1 --preload lugre_jax.execution.dask_preload

(what `lugre-jax worker tcp://SCHEDULER:8786` runs). Imported in the worker process before
any task, so the environment is in place before JAX and equinox are imported there: one
XLA thread per worker, and equinox's runtime checks as NaN (`runtime.worker_environment`).
Then a worker of one thread is pinned to a core of its own (`claim_core`), as the local
pool's workers are: unpinned, the two workers of a 2-core machine, sharing it with the
scheduler and the client, solved each member more slowly (docs/performance.md).
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path

from ..runtime import PIN_VARIABLE, worker_environment
from .processes import pin_to, usable_cpus  # the standard library only: reads no environment

os.environ.update(worker_environment())
_held: list = []  # the lock of this process's core, held while it lives


def claim_core(directory: str | os.PathLike | None = None) -> int | None:
    """Pin this process, every thread of it, to a core that no other process pinned this
    way holds, and return it; None (unpinned) where every core is held or pinning is not
    possible. A core is held by an exclusive lock on `directory`/CORE.lock (by default in
    the temporary directory, per user), which the OS releases when the process dies, so a
    replacement worker gets its predecessor's core. Once per process."""
    if _held:
        return _held[0][0]
    try:
        root = Path(directory or Path(tempfile.gettempdir()) / f"lugre-jax-cores-{os.getuid()}")
        root.mkdir(parents=True, exist_ok=True)
        for cpu in usable_cpus():
            handle = open(root / f"{cpu}.lock", "a+")  # noqa: SIM115 - held while it lives
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            _held.append((cpu, handle))
            pin_to(cpu)  # the threads Dask has started already too
            return cpu
    except (OSError, AttributeError):  # no affinity here (not Linux), no temporary directory
        pass
    return None


def dask_setup(worker) -> None:
    """Pin a worker of one thread to a core of its own (a worker of several threads would
    crowd them onto it; `worker_report` names that set-up). The sweep's client registers
    the rest (`dask_executor._Runtime`)."""
    if os.environ.get(PIN_VARIABLE) != "0" and getattr(worker.state, "nthreads", 1) == 1:
        claim_core()
