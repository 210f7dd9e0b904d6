"""Segments on a Dask cluster: a running scheduler (`tcp://HOST:PORT`) or our own (`local:N`).

Each segment of members is its own future, solved by a worker's session (its slots drained
at the end of the segment). A worker that dies mid-segment is replaced by Dask: the
scheduler reruns the segments it held on the other workers (up to
`distributed.scheduler.allowed-failures` deaths per segment), so the sweep sees every
segment's result exactly once; a segment that kills every worker it meets is bisected
down to the member that does, which gets status solver_failed.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import signal
import threading
import uuid
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from distributed import Client, KilledWorker, LocalCluster, Security, WorkerPlugin, as_completed
from distributed.core import rpc

from ..runtime import worker_environment
from . import faults, processes
from .dask_local import LocalWorkers, SchedulerError, parse_scheduler
from .executors import Recovery, SweepFailed

if TYPE_CHECKING:
    from .session import Rows, Session, SessionSpec

_PLUGIN_NAME = "lugre-jax-runtime"
# One task per worker thread at a time: Dask assigns a task to a worker when it is
# submitted, so a second one queued behind each would fix who solves what, and the worker
# that drew the costlier segments would finish last. Handed out as threads free up, the
# tasks balance as the pool's segments do, for one round trip per task, small against a
# task's solve (`benchmarks/dask_scaling.py`, docs/performance.md).
IN_FLIGHT_PER_THREAD = 1
LOCAL_START_TIMEOUT = 60.0  # s, for the workers of `local:N` to join (a bound on a hang)


class ChunkLostError(SweepFailed):
    """A segment was given up on: every worker that ran it died (Dask's `KilledWorker`)."""


class _Runtime(WorkerPlugin):
    """Worker set-up before its first task: float64, the compilation cache (`configure`),
    and the cluster's shared exports (`compiled.share_exports`).

    Runs when a worker joins (a replacement for a dead one included), before it is given
    tasks, so float64 is on before the worker creates any JAX array. Registering it again
    (a later sweep on the same scheduler) replaces it, so workers get this sweep's settings.
    """

    def __init__(self, cache_dir: str | None, ignore_sigint: bool):
        self.cache_dir = cache_dir
        self.ignore_sigint = ignore_sigint

    def setup(self, worker) -> None:
        if self.ignore_sigint:
            # Our own workers share the terminal: Ctrl-C goes to the parent, which cancels
            # the futures and closes the cluster, instead of killing workers mid-chunk.
            signal.signal(signal.SIGINT, signal.SIG_IGN)
        from .. import compiled
        from ..runtime import configure

        configure(self.cache_dir)
        compiled.share_exports(_SchedulerExports())


class _SchedulerExports:
    """Exports shared through the scheduler: one worker of the cluster traces a solve
    (under a cluster-wide lock), the others fetch it (`compiled.SharedExports`)."""

    def lock(self, name: str):
        from distributed import Lock

        return Lock(f"lugre-jax-export-{name}")

    def get(self, name: str) -> bytes | None:
        from distributed import get_client

        return get_client().get_metadata(["lugre-jax-exports", name], default=None)

    def put(self, name: str, data: bytes) -> None:
        from distributed import get_client

        get_client().set_metadata(["lugre-jax-exports", name], data)


_local = threading.local()  # a worker's threads each need slots of their own


def _session(spec: SessionSpec) -> Session:
    """This thread's session for `spec` (opened, its compiled solve loaded, on first use;
    of the class this worker's environment asks for, `faults.session_factory`)."""
    sessions = _local.__dict__.setdefault("sessions", {})
    return sessions.get(spec) or sessions.setdefault(spec, faults.session_factory()(spec))


def open_session(spec: SessionSpec) -> None:
    """This thread's session for `spec`, opened now: a Dask worker's first task, sent
    before the members are ready (`DaskExecutor`). Returns nothing: a task's result stays
    in the worker's memory, and a session is not data to keep there."""
    _session(spec)


def solve_segment(spec: SessionSpec, segment) -> Rows:
    """A whole segment in this thread's session for `spec`, run to its end: the unit of
    work on a Dask cluster (stateless tasks). The session, and its compiled solve, stays
    with the thread for the next task."""
    session = _session(spec)
    try:
        return session.solve_whole(segment.member, segment.values)
    except Exception:
        _local.sessions.pop(spec, None)  # its slots may hold anything now
        raise


def worker_report(dask_worker=None) -> dict[str, Any]:
    """What a Dask worker's set-up lacks (one line each), where its compiled solves came
    from (`compiled.origins`) and the core it is pinned to (None: unpinned): run on every
    worker by `DaskExecutor`."""
    import os

    from .. import compiled
    from ..runtime import SOLVER_XLA_FLAGS

    problems = []
    checks = os.environ.get("EQX_ON_ERROR", "raise")
    if compiled.equinox_checks_are_callbacks():
        problems.append(f"EQX_ON_ERROR is {checks!r}, not 'nan': a member's failure raises "
                        "instead of becoming its status, and solves are traced by every worker")
    flags = os.environ.get("XLA_FLAGS", "").split()
    if not all(flag in flags for flag in SOLVER_XLA_FLAGS.split()):
        problems.append(f"XLA_FLAGS lacks {SOLVER_XLA_FLAGS}: XLA's thread pools contend "
                        "with the other workers' for the cores")
    threads = getattr(getattr(dask_worker, "state", None), "nthreads", 1)
    if threads > 1:
        problems.append(f"{threads} threads: two segments share one process and its cores; "
                        "start workers with --nthreads 1")
    cores = processes.usable_cpus()
    return {"problems": problems, "solves": dict(compiled.origins),
            "core": cores[0] if len(cores) == 1 else None}  # fmt: skip


def _identify(address: str, timeout: float, connection_args: dict) -> dict[str, Any]:
    """Ask `address` who it is, within `timeout` seconds in all (`connection_args`: the
    client's TLS context, `Security.get_connection_args`).

    `Client` alone can wait forever on a port where something other than Dask listens (its
    handshake read has no timeout, dask/distributed#8071), so the first contact is bounded
    here; a thread keeps it off any event loop the caller runs.
    """

    async def identity():
        async with rpc(address, timeout=timeout, connection_args=connection_args) as remote:
            return await remote.identity()

    def bounded():
        return asyncio.run(asyncio.wait_for(identity(), timeout))

    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(bounded).result()


class DaskExecutor:
    """Solve segments on a Dask cluster, one future per segment.

    **Arguments:**

    - `scheduler`: `"tcp://HOST:PORT"` connects to a running scheduler (its workers need
      `lugre_jax` installed), `"tls://HOST:PORT"` to one that takes TLS only; `"local:N"`
      starts N single-threaded worker processes on 127.0.0.1, owned and closed by this
      executor.
    - `security`: a `distributed.Security` for a `tls://` scheduler (its CA, this client's
      certificate and key); None: Dask's config (`distributed.comm.tls`).
    - `connect_timeout`: seconds to reach the scheduler and for its first worker to join.
    - `cache_dir`: the workers' compilation cache (see `runtime.configure`; a path on the
      worker's machine).
    - `workers`: for `local:N`, its workers' zygote if started already (`make_executor`
      starts it before it imports this module, which imports distributed).
    - `spec`: the `SessionSpec` to come, if known: every worker opens its session (loads
      the compiled solve) at once, while the caller prepares the members.

    Workers of `local:N` are forked from one zygote (`dask_local.py`) with
    `worker_environment()` (one XLA thread, equinox's checks as NaN), as the worker pool's
    are; workers started by someone else keep their own.

    **Raises:** `SchedulerError` for a malformed address, a scheduler that cannot be reached
    (or that has no worker) within `connect_timeout`, or a local cluster that fails to start.
    """

    def __init__(self, scheduler: str, *, connect_timeout: float = 10.0,
                 cache_dir: str | None = None, workers: LocalWorkers | None = None,
                 spec: SessionSpec | None = None, security: Security | None = None):  # fmt: skip
        self.spec = scheduler
        self.connect_timeout = connect_timeout
        kind, target = parse_scheduler(scheduler)
        self.cluster: LocalCluster | None = None
        self.xla_flags: str | None = None
        self._closed = False
        self._last_description: dict[str, Any] = {"kind": "dask", "scheduler": scheduler}
        self.local: LocalWorkers | None = None
        if kind == "local":
            self.xla_flags = worker_environment()["XLA_FLAGS"]  # the zygote's (see there)
            # The zygote first: it imports distributed and JAX while this process starts
            # the scheduler, which has no workers of its own (they are the zygote's).
            self.local = workers if workers is not None else LocalWorkers(target)
            try:
                self.cluster = LocalCluster(n_workers=0, processes=True, host="127.0.0.1",
                                            dashboard_address="127.0.0.1:0")  # fmt: skip
            except Exception as exc:
                self.local.close()
                raise SchedulerError(
                    f"could not start a local Dask cluster ({scheduler}): {exc}"
                ) from exc
            self.local.start(self.cluster.scheduler_address)
            target = self.cluster
        else:
            security = security if security is not None else Security()  # Dask's config
            if kind == "tls" and not (security.tls_client_cert and security.tls_ca_file):
                raise SchedulerError(
                    f"{scheduler}: a TLS scheduler needs its CA and this client's certificate "
                    "and key: --tls-ca-file, --tls-cert, --tls-key, or distributed.comm.tls "
                    "(ca-file, client.cert, client.key) in Dask's config"
                )
            try:
                identity = _identify(target, connect_timeout,
                                     security.get_connection_args("client"))  # fmt: skip
            except TimeoutError:
                raise SchedulerError(
                    f"no Dask scheduler answered at {scheduler} within {connect_timeout:g} s "
                    "(is nothing, or something else, listening there?)"
                ) from None
            except Exception as exc:  # refused, reset, not Dask's protocol: all unusable
                raise SchedulerError(
                    f"could not reach a Dask scheduler at {scheduler}: {type(exc).__name__}: {exc}"
                ) from None
            if identity.get("type") != "Scheduler":
                server = identity.get("type", "unknown server")
                raise SchedulerError(f"{scheduler} is a Dask {server}, not a scheduler")
        try:
            self.client = Client(target, timeout=connect_timeout, set_as_default=False,
                                 security=security)  # fmt: skip
        except (OSError, TimeoutError) as exc:
            self._close_cluster()
            raise SchedulerError(
                f"could not reach the Dask scheduler at {scheduler} within "
                f"{connect_timeout:g} s ({exc})"
            ) from None
        self.address: str = self.client.scheduler.address
        try:
            if self.local is None:
                self.client.wait_for_workers(1, timeout=connect_timeout)
            else:  # all of them, so that the first segments are dealt to every worker
                self.client.wait_for_workers(self.local.size, timeout=LOCAL_START_TIMEOUT)
        except TimeoutError:
            self._shut_down()
            if self.local is not None:
                raise SchedulerError(f"the {scheduler} workers did not start within "
                                     f"{LOCAL_START_TIMEOUT:g} s") from None  # fmt: skip
            raise SchedulerError(
                f"the Dask scheduler at {scheduler} has no workers after {connect_timeout:g} s; "
                f"start some with `lugre-jax worker {self.address}`"
            ) from None
        try:
            self.client.register_plugin(
                _Runtime(cache_dir, ignore_sigint=self.cluster is not None), name=_PLUGIN_NAME
            )
            # Workers set up wrongly, named: `problems` (CLI: one warning line each).
            reports = self.client.run(worker_report)
            self.problems = {worker: report["problems"] for worker, report in reports.items()
                             if report["problems"]}  # fmt: skip
        except Exception:
            self._shut_down()
            raise
        self._opening = [] if spec is None else self._open_sessions(spec, list(reports))

    def _open_sessions(self, spec, workers: list[str]) -> list:
        """One `open_session` task on each worker, ahead of its segments (a worker runs
        its tasks in turn). Their futures are kept, or Dask would drop them; a failure is
        left to the segments, which meet it again and report it."""
        token = uuid.uuid4().hex
        return [self.client.submit(open_session, spec, workers=[worker], pure=False,
                                   allow_other_workers=False, key=f"open-{i}-{token}")
                for i, worker in enumerate(workers)]  # fmt: skip

    def run(self, spec, segments) -> Iterator[Any]:
        """Solve `segments` as Dask tasks (each a whole segment, run to its end on one
        worker: `solve_segment`); yield their rows as they complete.

        At most `IN_FLIGHT_PER_THREAD` tasks per worker thread are outstanding, so the
        client holds a bounded part of a sweep of any size. A task that fails is the
        failure policy's (`executors.Recovery`), as in the other executors: one whose solve
        raised is solved again; one whose worker died under it (Dask's `KilledWorker`,
        once the scheduler has rerun it `allowed-failures` times) is solved alone, once
        nothing else runs, and halved down to the member that still fails alone.
        """
        token = uuid.uuid4().hex  # keys unique per call: sweeps may share a scheduler
        recovery = Recovery(spec, segments)
        counter = 0
        waiting: set[str] = set()
        completed = as_completed(loop=self.client.loop)
        threads = max(1, sum(w["nthreads"] for w in self.client.scheduler_info(
            n_workers=-1)["workers"].values()))  # fmt: skip

        def submit(segment, alone: bool = False):
            nonlocal counter
            key = f"segment-{counter}-{token}"
            counter += 1
            recovery.give(key, segment, alone=alone)
            waiting.add(key)
            # In the order of the queue, most expensive first: Dask would otherwise run the
            # newest task that a worker holds first (the cheapest segment, of a cost order).
            completed.add(self.client.submit(solve_segment, spec, segment, pure=False,
                                             key=key, priority=-counter))  # fmt: skip

        def refill():
            while len(waiting) < IN_FLIGHT_PER_THREAD * threads:
                if (segment := recovery.next()) is None:
                    break
                submit(segment)
            if not waiting and (segment := recovery.next_alone()) is not None:
                submit(segment, alone=True)  # one at a time, once nothing else runs

        refill()
        try:
            for future in completed:
                waiting.discard(future.key)
                try:
                    rows = recovery.returned(future.key, self._result(future, future.key))
                except ChunkLostError:
                    rows = recovery.lost(future.key, retried=True)
                except SchedulerError:
                    raise
                except Exception as exc:  # noqa: BLE001 - the task's own: the policy's
                    rows = recovery.lost(future.key, error=f"{type(exc).__name__}: {exc}")
                if rows is not None:
                    yield rows
                refill()
        finally:
            if waiting and not self._closed:
                self.client.cancel([f for f in self.client.futures.values()
                                    if f.key in waiting])  # fmt: skip

    def _result(self, future, name: str) -> Any:
        if future.cancelled():
            raise SchedulerError(
                f"task {name} was cancelled: the Dask scheduler at {self.address} was lost "
                "or restarted"
            )
        if future.status == "error":
            exc = future.exception()
            if isinstance(exc, KilledWorker):
                raise ChunkLostError(
                    f"task {name}: every Dask worker that ran it died ({exc})"
                ) from exc
        return future.result()  # a task's own exception is raised here

    def describe(self) -> dict[str, Any]:
        if self._closed:  # what the cluster was when it was closed
            return self._last_description
        info = self.client.scheduler_info(n_workers=-1)
        workers = info["workers"]
        dashboard = "dashboard" in info.get("services", {})
        reports = self.client.run(worker_report)
        return {
            "kind": "dask",
            "scheduler": self.address,
            "cluster": self.spec if self.cluster is not None else "external",
            "workers": sorted(workers),
            "threads": sum(w["nthreads"] for w in workers.values()),
            "dashboard": self.client.dashboard_link if dashboard else None,
            "xla_flags": self.xla_flags,
            # Per worker: what its set-up lacks, and how it got each compiled solve
            # ("traced": the one worker that traced it; "shared": fetched from the
            # scheduler; "file" or "executable": this machine's cache, `compiled.origins`).
            "worker_problems": {w: r["problems"] for w, r in reports.items() if r["problems"]},
            "solves": {w: r["solves"] for w, r in reports.items()},
            "cores": {w: r["core"] for w, r in reports.items()},  # None: unpinned
        }

    def close(self) -> None:
        """Close the client (and our own cluster); the results have all been yielded."""
        self._shut_down()

    def terminate(self) -> None:
        """Cancel every outstanding task, then close the client (and our own cluster)."""
        if not self._closed:
            try:
                self.client.cancel(list(self.client.futures.values()), force=True)
            except Exception:
                pass  # shutting down anyway: a lost scheduler cannot cancel
        self._shut_down()

    def _shut_down(self) -> None:
        if self._closed:
            return
        if hasattr(self, "address"):
            try:
                self._last_description = self.describe()
            except Exception:
                self._last_description["scheduler"] = self.address
        self._closed = True
        try:
            self.client.close(timeout=self.connect_timeout)
        finally:
            self._close_cluster()

    def _close_cluster(self) -> None:
        if self.local is not None:  # its workers first: the scheduler then has none to ask
            self.local.close()
        if self.cluster is not None:
            self.cluster.close(timeout=self.connect_timeout)

    def __enter__(self) -> DaskExecutor:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
