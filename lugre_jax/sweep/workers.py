"""Local worker processes: each runs one `Session` over the segments this process hands it.

One process keeps one core busy (XLA's while loops are sequential), so the cores are used
by worker processes, started when the pool is made (first thing in a sweep, so that their
start-up, mostly importing JAX, overlaps this process's own). They are forked from one
process that has imported what a worker needs but not started XLA (`zygote_main`): the
cores are the limit at start-up, and JAX's import is then paid once, not once a worker.
This process only coordinates: it imports no JAX, hands out segments, collects rows and watches the
workers. Each worker takes a segment whenever its loop has loaded the previous one (its
slots keep their members between segments), so both finish together (the segments shrink
towards the end of the queue, `queue.segments`).

A worker that dies (SIGKILL, the OOM killer) is noticed at once (its process sentinel) and
replaced; the members it held are solved again (`executors.Ledger`).
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing.connection
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..runtime import worker_environment
from .executors import IN_FLIGHT, MAX_ERRORS_IN_A_ROW, Ledger, Segment, SweepFailed, failed
from .session import Rows, SessionSpec

# A worker is given its next segment while it still solves the current one, so it never
# waits for this process; more would let one worker hoard the end of the queue.
AHEAD = IN_FLIGHT - 1
# Each worker's slots take in a segment at once: the first worker ready would take every
# member of a small sweep before the others are. So the first segments wait until every
# worker is ready, or this long after the first one is.
READY_WAIT = 5.0  # seconds
MAX_RESPAWNS = 8  # per run: a machine that keeps killing workers is not worth fighting


def preload() -> None:
    """What a worker imports to load a compiled solve, beyond this module's own imports:
    JAX (its backend starts later, at the first computation)."""
    import jax.experimental.serialize_executable  # noqa: F401

    from .. import compiled  # noqa: F401
    from ..solver import slots_compiled  # noqa: F401


def worker_main(connection, index: int, cache_dir: str | None, cpu: int | None) -> None:
    """A worker process (its environment set at spawn: `runtime.worker_environment`).

    Requests: ("session", spec) → ("ready", index, where each compiled solve came from:
    `compiled.origins`); ("solve", epoch, segment) → ("rows", epoch, rows) or ("error",
    epoch, text); ("finish", epoch) → ("finished", epoch, rows) or ("error", epoch, text);
    ("fresh",) → empty slots, then "ready"; ("stop",) ends it. The epoch lets the
    coordinator drop the answers to requests sent before a "fresh".
    """
    # Ctrl-C goes to the coordinator, which stops the workers: a worker must not die
    # half-way through a reply. And a worker dies with its coordinator, whatever kills it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    pin_to(cpu)
    from .. import compiled
    from ..runtime import configure
    from .executors import solve_alone
    from .session import Session, doom

    configure(cache_dir)
    sessions: dict[SessionSpec, Session] = {}
    session = spec = None
    while True:
        request = connection.recv()
        kind = request[0]
        try:
            if kind == "session":
                spec = request[1]
                session = sessions.get(spec) or sessions.setdefault(spec, Session(spec))
                connection.send(("ready", index, dict(compiled.origins)))
            elif kind == "fresh":  # after a failure: start the slots empty
                session = sessions[spec] = Session(spec)
                connection.send(("ready", index, dict(compiled.origins)))
            elif kind in ("solve", "alone"):
                _, ident, segment = request
                doom(segment.member)
                if kind == "solve":
                    rows = session.solve(segment.member, segment.values)
                else:
                    rows = solve_alone(Session(spec), spec, segment)
                connection.send(("rows", ident, rows))
            elif kind == "finish":
                connection.send(("finished", request[1], session.finish()))
            elif kind == "stop":
                # Everything it owes is sent: skip the interpreter's teardown (JAX's and
                # XLA's take ~0.5 s, which the sweep would wait for).
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(0)
        except Exception as exc:  # noqa: BLE001 - reported; the coordinator decides
            connection.send(("error", request[1] if len(request) > 1 else None,
                             f"{type(exc).__name__}: {exc}"))  # fmt: skip


def zygote_main(cache_dir: str | None, report: int,
                workers: list[tuple[int, int, int | None]]) -> None:  # fmt: skip
    """Import what a worker needs, fork one worker per (socket fd, index, cpu), report
    their pids ("index pid" lines on the pipe `report`), reap them, exit when the last
    has ended.

    Forked before XLA starts any thread (JAX starts its backend at the first computation;
    it warns at a fork after that): each worker starts its own backend."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    preload()
    children = {}
    for number, (fd, index, cpu) in enumerate(workers):
        pid = os.fork()
        if pid == 0:
            try:
                os.close(report)
                for other, _, _ in workers[number + 1 :]:  # the earlier ones are closed
                    os.close(other)
                worker_main(multiprocessing.connection.Connection(fd), index, cache_dir, cpu)
            finally:
                os._exit(1)
        children[pid] = index
        os.close(fd)
    with os.fdopen(report, "w") as pipe:
        pipe.write("".join(f"{index} {pid}\n" for pid, index in children.items()))
    while children:
        try:
            pid, _ = os.wait()
        except ChildProcessError:
            break
        children.pop(pid, None)
    os._exit(0)


def die_with_parent() -> None:
    """Linux: SIGKILL this process when its parent dies (prctl PR_SET_PDEATHSIG), or now
    if it died already."""
    parent = os.getppid()
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return  # elsewhere: the closed socket ends it at its next request
    if os.getppid() != parent:  # it died before it was watched
        os._exit(1)


def pin_to(cpu: int | None) -> None:
    """Run this process, every thread it has started already, on core `cpu` only (None:
    anywhere), where the OS allows it; threads it starts later inherit the core."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return
    try:
        threads = [int(thread) for thread in os.listdir("/proc/self/task")]
    except OSError:  # no /proc: the calling thread only
        threads = [0]
    for thread in threads:
        with contextlib.suppress(OSError):  # one that ended meanwhile
            os.sched_setaffinity(thread, {cpu})


def core_of(index: int, workers: int) -> int | None:
    """The core that worker `index` of `workers` is pinned to: one each, where this process
    may run on enough of them; None (unpinned) otherwise."""
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    return cpus[index % workers] if len(cpus) >= workers else None


def parent_pid(pid: int) -> int | None:
    """The parent of process `pid`, if it is alive (not a zombie); None if not (Linux's
    /proc)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    # pid (comm) state ppid ...: comm may hold spaces, so split after its ')'.
    state, ppid = stat.rsplit(")", 1)[1].split()[:2]
    return None if state == "Z" else int(ppid)


class _Zygote:
    """The process that forked some of the workers (`zygote_main`), and their pids."""

    def __init__(self, process: subprocess.Popen, report):
        self.process, self.report = process, report  # `report`: the pipe of its pids
        self.pids: dict[int, int] = {}

    def pid(self, index: int) -> int | None:
        """The pid of worker `index` (read from the zygote's report, which comes as soon
        as it has forked them); None if the zygote died first."""
        while index not in self.pids and not self.report.closed:
            line = self.report.readline()
            if not line:
                return None
            worker, pid = line.split()
            self.pids[int(worker)] = int(pid)
        return self.pids.get(index)

    def end(self, kill: bool = False) -> None:
        """Wait for it to exit once its workers have (`kill`: do not wait), then kill it
        (its workers die with it: `die_with_parent`); the pids it reported stay known."""
        try:
            self.process.wait(timeout=0 if kill else 5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        self.pids.update((int(w), int(p)) for w, p in (line.split() for line in self.report))
        self.report.close()


class _Forked:
    """A forked worker as a process handle (`kill`, `wait`): it is the zygote's child, not
    this process's, so it is watched through its pid."""

    def __init__(self, zygote: _Zygote, index: int):
        self.zygote, self.index = zygote, index

    def _alive(self) -> bool:
        """Whether the worker's pid is still the worker: a live child of the zygote (a pid
        is free for reuse once the zygote has reaped it)."""
        pid = self.zygote.pid(self.index)
        return pid is not None and parent_pid(pid) == self.zygote.process.pid

    def kill(self) -> None:
        if self._alive():
            try:
                os.kill(self.zygote.pid(self.index), signal.SIGKILL)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float | None = None) -> None:
        """Until the worker is gone (the zygote reaps its children at once)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._alive():
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"worker {self.index}", timeout)
            time.sleep(0.005)


class _Worker:
    """A worker process as the coordinator sees it."""

    def __init__(self, index, process: subprocess.Popen | _Forked, connection):
        self.index, self.process, self.connection = index, process, connection
        self.ready = False
        self.in_flight = 0  # segments sent, not yet answered
        self.finishing = False
        self.errors = 0  # in a row
        self.members = 0  # returned, over its lifetime
        self.busy = 0.0  # seconds spent solving
        self.last = 0.0  # when its last rows came back, from the start of the run
        self.solves: dict[str, str] = {}  # its compiled solves: "traced", "file"...
        self.epoch = 0  # raised at each "fresh": answers to earlier requests are dropped
        self.spec: SessionSpec | None = None  # the session it was last asked to open
        self.started = time.perf_counter()  # when it was last asked for a "ready"

    def open(self, spec: SessionSpec) -> None:
        """Ask it to load `spec`'s compiled solve; it answers "ready"."""
        self.spec = spec
        self._ask_ready(("session", spec))

    def fresh(self) -> None:
        """Ask it for a fresh session (its slots emptied); it answers "ready"."""
        self._ask_ready(("fresh",))

    def _ask_ready(self, message) -> None:
        self.ready = False
        self.started = time.perf_counter()  # `seconds_to_ready` counts from here
        self.send(message)

    def send(self, message) -> None:
        """Send, unless the worker has died: its closed socket is seen by the next `wait`
        (and its members given back then)."""
        try:
            self.connection.send(message)
        except OSError:  # BrokenPipeError, ConnectionResetError: it died meanwhile
            pass


class WorkerPool:
    """`workers` local worker processes, started now (see the module docstring); given
    `spec`, they load its compiled solve as soon as they have imported JAX, while the
    caller is still preparing the members."""

    def __init__(self, workers: int, cache_dir: str | None = None, *, pin: bool = True,
                 spec: SessionSpec | None = None):  # fmt: skip
        if workers < 1:
            raise ValueError(f"a worker pool needs at least 1 worker, got {workers}")
        self.size, self.cache_dir, self.pin, self.spec = workers, cache_dir, pin, spec
        self.workers: dict[int, _Worker] = {}
        self.respawned = 0
        self.deaths = 0
        self.ready_seconds: list[float] = []
        self._next_index = 0
        self._closed = False
        self._zygote: _Zygote | None = None
        self.first_dealt: float | None = None  # see `executors.Executor`
        if workers > 1 and sys.platform == "linux":  # `_Forked` reads /proc
            self._fork(workers)
        else:
            for _ in range(workers):
                self._spawn()

    def _command(self, *args: str) -> list[str]:
        return [sys.executable, "-m", "lugre_jax.sweep.workers", *args]

    def _socket(self) -> tuple[int, socket.socket, socket.socket, int | None]:
        """The next worker's index, both ends of its socket, and its core (if pinned)."""
        index = self._next_index
        self._next_index += 1
        ours, theirs = socket.socketpair()
        cpu = core_of(index, self.size) if self.pin else None
        return index, ours, theirs, cpu

    def _start(self, command: list[str], fds: list[int]) -> subprocess.Popen:
        return subprocess.Popen(command, env={**os.environ, **worker_environment()},
                                pass_fds=fds, stdin=subprocess.DEVNULL)  # fmt: skip

    def _register(self, index: int, process, ours: socket.socket) -> _Worker:
        connection = multiprocessing.connection.Connection(ours.detach())
        worker = _Worker(index, process, connection)
        self.workers[index] = worker
        if self.spec is not None:
            worker.open(self.spec)
        return worker

    def _fork(self, workers: int) -> None:
        """`workers` workers forked by one zygote (`python -m lugre_jax.sweep.workers
        --fork CACHE_DIR REPORT_FD FD:INDEX:CPU...`)."""
        ends = [self._socket() for _ in range(workers)]
        where = [f"{theirs.fileno()}:{index}:{'' if cpu is None else cpu}"
                 for index, _, theirs, cpu in ends]  # fmt: skip
        report, theirs_report = os.pipe()
        fds = [theirs_report] + [theirs.fileno() for _, _, theirs, _ in ends]
        process = self._start(self._command("--fork", self.cache_dir or "",
                                            str(theirs_report), *where), fds)  # fmt: skip
        os.close(theirs_report)
        self._zygote = _Zygote(process, os.fdopen(report))
        for index, ours, theirs, _ in ends:
            theirs.close()
            self._register(index, _Forked(self._zygote, index), ours)

    def _spawn(self) -> _Worker:
        """A worker process of its own (`python -m lugre_jax.sweep.workers FD INDEX
        CACHE_DIR CPU`, not multiprocessing's spawn: that would import the caller's
        __main__ again), on its end of a socket: a pool's only worker, or a replacement
        for a worker that died."""
        index, ours, theirs, cpu = self._socket()
        process = self._start(self._command(str(theirs.fileno()), str(index),
                                            self.cache_dir or "", "" if cpu is None else str(cpu)),
                              [theirs.fileno()])  # fmt: skip
        theirs.close()
        return self._register(index, process, ours)

    def run(self, spec: SessionSpec, segments: Iterable[Segment]) -> Iterator[Rows]:
        """Solve `segments` on the workers; yield rows as members finish, each once."""
        ledger = Ledger()
        started = time.perf_counter()
        pending: collections.deque[Segment] = collections.deque()
        alone: collections.deque[Segment] = collections.deque()
        source = iter(segments)
        # A solve not compiled on this machine yet is compiled by the first worker to ask
        # for it while the others wait for it (`compiled.exported`), then load it.
        self.spec = spec  # what a replacement worker opens
        for worker in self.workers.values():
            worker.finishing = False
            worker.in_flight = 0
            if worker.spec != spec:  # not opened at spawn (or by the previous run)
                worker.open(spec)
        finished: set[int] = set()
        isolating: int | None = None
        # Workers open on `spec` since an earlier run are ready already: no "ready" will
        # come from them to start the dealing (a design study's iterations, one run each).
        first_ready: float | None = started if any(w.ready for w in self.workers.values()) \
            else None  # fmt: skip
        holding = True  # the first segments wait for every worker (READY_WAIT)

        def feed(worker: _Worker, most: int = IN_FLIGHT):
            if holding:
                return
            for _ in range(most):
                if not (worker.ready and not worker.finishing and worker.in_flight <= AHEAD):
                    return
                segment = pending.popleft() if pending else next(source, None)
                if segment is None:
                    if worker.in_flight == 0:
                        worker.finishing = True
                        worker.send(("finish", worker.epoch))
                    return
                ledger.give(worker.index, segment)
                worker.send(("solve", worker.epoch, segment))
                worker.in_flight += 1

        def lost(worker: _Worker) -> Rows | None:
            """`worker` lost what it held (it died, or its solve raised): its members go
            back to the queue, those caught twice to be solved alone; a member that was
            being solved alone gets its own failed row, returned."""
            nonlocal isolating
            again, lone = ledger.fail(worker.index)
            finished.discard(worker.index)
            if isolating == worker.index:
                isolating = None
                return failed(spec, (lone or again)[0])
            pending.extend(again)
            alone.extend(lone)
            return None

        while len(finished) < len(self.workers) or alone or isolating is not None:
            if len(finished) == len(self.workers) and isolating is None and alone:
                # Members caught in two failures: one at a time, alone, on a fresh worker.
                segment = alone.popleft()
                worker = self.workers[min(self.workers)]
                member = segment.take(np.arange(len(segment)) == 0)
                if len(segment) > 1:
                    alone.appendleft(segment.take(np.arange(len(segment)) > 0))
                ledger.give(worker.index, member)
                worker.send(("alone", worker.epoch, member))
                worker.in_flight += 1
                isolating = worker.index
                continue
            if holding and first_ready is not None and (
                all(w.ready for w in self.workers.values())
                or time.perf_counter() - first_ready > READY_WAIT
            ):
                holding = False
                self.first_dealt = time.perf_counter()
                # One segment each in turn: the first segments are the most expensive.
                for _ in range(IN_FLIGHT):
                    for worker in self.workers.values():
                        feed(worker, most=1)
            live = {w.connection: w for w in self.workers.values()}
            timeout = None
            if holding and first_ready is not None:
                timeout = max(0.0, READY_WAIT - (time.perf_counter() - first_ready))
            for handle in multiprocessing.connection.wait(list(live), timeout):
                worker = live[handle]
                try:
                    message = worker.connection.recv()
                except (EOFError, OSError):  # the socket closed: the worker died
                    message = None
                if message is None:
                    if (rows := lost(worker)) is not None:
                        yield rows
                    self._replace(worker)  # it opens `spec`
                    continue
                kind = message[0]
                if kind in ("rows", "finished", "error") and message[1] != worker.epoch:
                    continue  # an answer from before a "fresh": its members went elsewhere
                if kind == "ready":
                    worker.ready = True
                    worker.solves = message[2]
                    first_ready = time.perf_counter() if first_ready is None else first_ready
                    self.ready_seconds.append(time.perf_counter() - worker.started)
                    feed(worker)
                elif kind == "rows":
                    worker.errors = 0
                    worker.in_flight -= 1
                    rows = message[2]
                    self._account(worker, rows, started)
                    ledger.returned(worker.index, rows)
                    if isolating == worker.index:
                        isolating = None
                    yield rows
                    feed(worker)
                elif kind == "finished":
                    worker.errors = 0
                    rows = message[2]
                    self._account(worker, rows, started)
                    ledger.returned(worker.index, rows)
                    yield rows
                    again, _ = ledger.fail(worker.index)  # nothing should be left
                    pending.extend(again)
                    if pending:
                        worker.finishing = False
                        feed(worker)
                    else:
                        finished.add(worker.index)
                elif kind == "error":
                    worker.errors += 1
                    if worker.errors >= MAX_ERRORS_IN_A_ROW:
                        raise SweepFailed(
                            f"worker {worker.index} failed {worker.errors} times in a row, "
                            f"last: {message[2]}"
                        )
                    # The worker's slots are suspect: start them empty, solve its members
                    # again; what it answers to the requests sent before is dropped.
                    worker.in_flight = 0
                    worker.finishing = False
                    worker.epoch += 1
                    if (rows := lost(worker)) is not None:
                        yield rows
                    worker.fresh()
            # Members given back by a failure go to whoever is free.
            for worker in self.workers.values():
                if worker.index in finished and pending:
                    finished.discard(worker.index)
                    worker.finishing = False
                    feed(worker)

    def _account(self, worker: _Worker, rows: Rows, started: float) -> None:
        worker.members += len(rows)
        worker.busy += rows.seconds
        worker.last = time.perf_counter() - started

    def _replace(self, worker: _Worker) -> _Worker:
        self.deaths += 1
        del self.workers[worker.index]
        worker.connection.close()
        worker.process.kill()
        worker.process.wait(timeout=10)
        if self.respawned >= MAX_RESPAWNS:
            raise SweepFailed(
                f"{self.respawned} worker processes died during this sweep "
                "(out of memory?)"
            )
        self.respawned += 1
        return self._spawn()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for worker in self.workers.values():
            try:
                worker.send(("stop",))
            except (OSError, BrokenPipeError):
                pass
        for worker in self.workers.values():
            try:
                worker.process.wait(timeout=5)
            except subprocess.TimeoutExpired:
                worker.process.kill()
                worker.process.wait()
            worker.connection.close()
        if self._zygote is not None:
            self._zygote.end()

    def terminate(self) -> None:
        self._closed = True
        # The zygote first: its workers die with it, and a zygote still importing JAX would
        # otherwise keep `_Forked.kill` waiting for its report of their pids.
        if self._zygote is not None:
            self._zygote.end(kill=True)
        for worker in self.workers.values():
            worker.process.kill()
        for worker in self.workers.values():
            worker.process.wait(timeout=10)
            worker.connection.close()

    def describe(self) -> dict[str, Any]:
        return {"kind": "process-pool", "workers": self.size, "pinned": self.pin
                and core_of(0, self.size) is not None, "worker_deaths": self.deaths,
                "seconds_to_ready": [round(s, 3) for s in self.ready_seconds],
                # Per worker (by index): members solved, seconds busy solving, when its
                # last rows came back (from the start of the last run: how even the split)
                # and where its compiled solves came from (traced here, or loaded).
                "per_worker": {w.index: {"members": w.members, "busy_s": round(w.busy, 3),
                                         "last_result_s": round(w.last, 3),
                                         "solves": w.solves}
                               for w in self.workers.values()},
                "xla_flags": worker_environment()["XLA_FLAGS"]}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    """`python -m lugre_jax.sweep.workers FD INDEX CACHE_DIR CPU`, one worker, or
    `... --fork CACHE_DIR REPORT_FD FD:INDEX:CPU...`, a zygote (`WorkerPool` runs them)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[0] == "--fork":
        workers = [(int(fd), int(index), int(cpu) if cpu else None)
                   for fd, index, cpu in (spec.split(":") for spec in argv[3:])]  # fmt: skip
        zygote_main(argv[1] or None, int(argv[2]), workers)
        return
    fd, index, cache_dir, cpu = argv
    connection = multiprocessing.connection.Connection(int(fd))
    worker_main(connection, int(index), cache_dir or None, int(cpu) if cpu else None)


if __name__ == "__main__":
    main()
