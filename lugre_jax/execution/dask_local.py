"""`local:N`: a Dask cluster on this machine whose workers start as the worker pool's do.

Dask's own `LocalCluster` spawns a nanny and a worker process for each worker, and each
worker imports distributed, then JAX: on a machine of few cores, most of the time to the
first task (`benchmarks/dask_scaling.py`, docs/performance.md). Here the scheduler runs
in the sweep's process (a `LocalCluster` with no workers of its own, `dask_executor.py`),
and one zygote process, started first thing so that its imports overlap the sweep's own
import of distributed, imports distributed and JAX once and forks N single-threaded
`distributed.Worker`s from there (`processes.zygote_main`, as the pool's are).

The zygote also stands in for Dask's nannies: a worker that dies (SIGKILL, the OOM killer)
is forked again, up to `MAX_RESPAWNS` times, while the scheduler reruns the tasks it held
on the others. Closing the zygote's stdin (the sweep's end, or the sweep's process dying)
kills its workers: by then their results are in, so they are not asked to close politely.

This module imports neither distributed nor JAX (nor NumPy) where it is imported, so that
the sweep can start the zygote first thing; only the zygote and its workers do.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

from .. import interrupts
from ..errors import UsageError
from ..paths import input_file_problem
from ..runtime import worker_environment
from .processes import MAX_RESPAWNS, core_of, die_with_parent, pin_to, zygote_main

_REMOTE = re.compile(r"(?P<scheme>tcp|tls)://(?P<host>\[[0-9a-fA-F:.]+\]|[^:/\[\]]+)"
                     r":(?P<port>\d{1,5})")  # fmt: skip
_LOCAL = re.compile(r"local:(?P<workers>\d+)")


class SchedulerError(UsageError):
    """The Dask scheduler is malformed, unreachable, has no workers, or was lost mid-run."""


def parse_scheduler(scheduler: str) -> tuple[str, str | int]:
    """`"tcp://HOST:PORT"` → `("tcp", address)`, `"tls://HOST:PORT"` → `("tls", address)`;
    `"local:N"` → `("local", N)`.

    Raises `SchedulerError` for anything else.
    """
    text = scheduler.strip() if isinstance(scheduler, str) else ""
    if (match := _REMOTE.fullmatch(text)) and 0 < int(match["port"]) < 65536:
        return match["scheme"], text
    if match := _LOCAL.fullmatch(text):
        workers = int(match["workers"])
        if workers >= 1:
            return "local", workers
        raise SchedulerError(f"scheduler {scheduler!r}: local:N needs N >= 1 workers")
    raise SchedulerError(
        f"scheduler {scheduler!r} is not 'tcp://HOST:PORT' or 'tls://HOST:PORT' (a running "
        "Dask scheduler) or 'local:N' (N worker processes on this machine)"
    )


# Dask's own TLS options (`distributed.comm.tls`), as `dask scheduler` and `dask worker`
# take them: one CA that signs every certificate of the cluster, and this process's
# certificate and key. Dask's TLS is mutual: a peer without a certificate of that CA is
# refused, whichever side it is.
TLS_FLAGS = {"ca_file": "--tls-ca-file", "cert": "--tls-cert", "key": "--tls-key"}


def tls_config(ca_file: str | None, cert: str | None, key: str | None) -> dict[str, object]:
    """Dask config for a client of a TLS cluster (for `dask.config.set`): the flags that
    were given, encryption required; {} when none was. A file that is not there is a
    `SchedulerError`, named."""
    given = {"ca_file": ca_file, "cert": cert, "key": key}
    for name, path in given.items():
        if path is not None and (problem := input_file_problem(path)):
            raise SchedulerError(f"{TLS_FLAGS[name]} {path}: {problem}")
    if all(path is None for path in given.values()):
        return {}
    settings: dict[str, object] = {"distributed.comm.require-encryption": True}
    if ca_file is not None:
        settings["distributed.comm.tls.ca-file"] = os.path.abspath(ca_file)
    for name in ("cert", "key"):
        if given[name] is not None:
            settings[f"distributed.comm.tls.client.{name}"] = os.path.abspath(given[name])
    return settings


def interface_toward(address: str) -> str | None:
    """The IP address of this machine's interface that reaches the scheduler at `address`
    (`tcp://` or `tls://HOST:PORT`), from the route the OS would take (a UDP socket's
    connect sends nothing); None where it cannot be told (a malformed address, no route).
    A worker listens there rather than on every interface."""
    import socket

    match = _REMOTE.fullmatch(address.strip())
    if match is None:
        return None
    host = match["host"].strip("[]")
    try:
        family, _, _, _, target = socket.getaddrinfo(host, int(match["port"]),
                                                     type=socket.SOCK_DGRAM)[0]  # fmt: skip
        with socket.socket(family, socket.SOCK_DGRAM) as sock:
            sock.connect(target)
            return sock.getsockname()[0]
    except OSError:
        return None


def start_local(scheduler: str) -> LocalWorkers | None:
    """The zygote of the workers of `scheduler`, started now, if it is `local:N`; None
    otherwise (a malformed address is reported where the executor is made)."""
    try:
        kind, target = parse_scheduler(scheduler)
    except SchedulerError:
        return None
    return LocalWorkers(target) if kind == "local" else None


class LocalWorkers:
    """The zygote of `workers` Dask workers, started now: it imports what they need, and
    forks them once `start` has told it the scheduler's address."""

    def __init__(self, workers: int):
        self.size = workers
        # This process's sys.path, as multiprocessing's spawn passes it: tasks may name
        # functions of modules found only there (a test's, a script's).
        with interrupts.children():  # Ctrl-C is the sweep's: it closes the workers
            self.process = subprocess.Popen(
                [sys.executable, "-m", "lugre_jax.execution.dask_local", str(workers),
                 json.dumps(sys.path)],
                env={**os.environ, **worker_environment()}, stdin=subprocess.PIPE,
            )  # fmt: skip

    def start(self, address: str) -> None:
        """Fork the workers, to join the scheduler at `address`."""
        try:
            self.process.stdin.write(f"{address}\n".encode())
            self.process.stdin.flush()
        except OSError:  # the zygote died: the wait for the workers names it
            pass

    def close(self) -> None:
        """Kill the workers and the zygote; wait for them."""
        if self.process.stdin.closed:
            return
        try:
            self.process.stdin.close()
        except OSError:
            pass
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:  # its workers die with it
            self.process.kill()
            self.process.wait()


def _serve(address: str, name: str, cpu: int | None) -> None:
    """A forked worker: one `distributed.Worker` of one thread, until it is closed."""
    import asyncio
    import logging

    from distributed import Worker

    logging.getLogger("distributed").setLevel(logging.WARNING)  # as LocalCluster's workers
    die_with_parent()
    pin_to(cpu)

    async def serve():
        async with Worker(address, nthreads=1, name=name, host="127.0.0.1",
                          death_timeout=60) as worker:  # fmt: skip
            await worker.finished()

    asyncio.run(serve())


def fork_workers(workers: int) -> None:
    """The zygote of `local:N`: imports distributed and what a worker needs, reads the
    scheduler's address from stdin, forks `workers` workers (one core each where there
    are enough), replaces each that dies, and kills them all at the end of stdin."""

    def prepare():
        import distributed  # noqa: F401

        from .session import preload

        preload()
        address = sys.stdin.readline().strip()
        if not address:  # the sweep ended before it started the scheduler
            return None
        return lambda slot, number: _serve(address, f"local-{number}", core_of(slot, workers))

    zygote_main(prepare, workers, respawns=MAX_RESPAWNS)


if __name__ == "__main__":
    sys.path[:] = json.loads(sys.argv[2])
    fork_workers(int(sys.argv[1]))
