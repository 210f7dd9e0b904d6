"""Local worker processes: each runs one `Session` over the segments this process hands it.

One process keeps one core busy (XLA's while loops are sequential), so the cores are used
by worker processes, started when the pool is made (first thing in a sweep, so that their
start-up, mostly importing JAX, overlaps this process's own). They are forked from one
process that has imported what a worker needs but not started XLA (a zygote,
`processes.zygote_main`): the cores are the limit at start-up, and JAX's import is then
paid once, not once a worker. This process only coordinates: it imports no JAX, hands out
segments, collects rows and watches the workers. Each worker takes a segment whenever its
loop has loaded the previous one (its slots keep their members between segments), so
both finish together (the segments shrink towards the end of the queue,
`queue.segments`).

A worker that dies (SIGKILL, the OOM killer) is noticed at once (its socket closes) and
replaced; what becomes of the members it held, or of those of a solve that raised, is the
failure policy's to say (`executors.Recovery`).
"""

from __future__ import annotations

import multiprocessing.connection
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any

from .. import interrupts
from ..runtime import worker_environment
from .executors import IN_FLIGHT, Recovery, Segment, SweepFailed
from .processes import MAX_RESPAWNS, core_of, die_with_parent, parent_pid, pin_to, zygote_main
from .session import Rows, SessionSpec, preload

# A worker is given its next segment while it still solves the current one, so it never
# waits for this process; more would let one worker hoard the end of the queue.
AHEAD = IN_FLIGHT - 1
# Each worker's slots take in a segment at once: the first worker ready would take every
# member of a small sweep before the others are. So the first segments wait until every
# worker is ready, or this long after the first one is.
READY_WAIT = 5.0  # seconds


def worker_main(connection, index: int, cache_dir: str | None, cpu: int | None) -> None:
    """A worker process (its environment set at spawn: `runtime.worker_environment`).

    Requests: ("session", spec) → ("ready", index, where each compiled solve came from:
    `compiled.origins`); ("solve", epoch, segment) → ("rows", epoch, rows) or ("error",
    epoch, text); ("alone", epoch, segment), the same in a fresh session run to its end;
    ("finish", epoch) → ("finished", epoch, rows) or ("error", epoch, text); ("fresh",) →
    empty slots, then "ready"; ("stop",) ends it. The epoch lets the coordinator drop the
    answers to requests sent before a "fresh".
    """
    # Ctrl-C goes to the coordinator, which stops the workers: a worker must not die
    # half-way through a reply. And a worker dies with its coordinator, whatever kills it.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent()
    pin_to(cpu)
    from .. import compiled
    from ..runtime import configure
    from .faults import session_factory

    configure(cache_dir)
    new_session = session_factory()
    sessions = {}
    session = spec = None
    while True:
        request = connection.recv()
        kind = request[0]
        try:
            if kind == "session":
                spec = request[1]
                session = sessions.get(spec) or sessions.setdefault(spec, new_session(spec))
                connection.send(("ready", index, dict(compiled.origins)))
            elif kind == "fresh":  # after a failure: start the slots empty
                session = sessions[spec] = new_session(spec)
                connection.send(("ready", index, dict(compiled.origins)))
            elif kind == "solve":
                _, epoch, segment = request
                connection.send(("rows", epoch, session.solve(segment.member, segment.values)))
            elif kind == "alone":
                _, epoch, segment = request
                rows = new_session(spec).solve_whole(segment.member, segment.values)
                connection.send(("rows", epoch, rows))
            elif kind == "finish":
                connection.send(("finished", request[1], session.finish()))
            elif kind == "stop":
                # Everything it owes is sent: skip the interpreter's teardown (JAX's and
                # XLA's), which the sweep would wait for.
                sys.stdout.flush()
                sys.stderr.flush()
                os._exit(0)
        except Exception as exc:  # noqa: BLE001 - reported; the failure policy decides
            connection.send(("error", request[1] if len(request) > 1 else None,
                             f"{type(exc).__name__}: {exc}"))  # fmt: skip


def fork_workers(cache_dir: str | None, report: int,
                 workers: list[tuple[int, int, int | None]]) -> None:  # fmt: skip
    """The pool's zygote: forks one worker per (socket fd, index, cpu), reports their pids
    on the pipe `report` ("slot pid" lines, slot: the place in `workers`)."""

    def prepare():
        preload()

        def worker(slot: int, number: int) -> None:
            fd, index, cpu = workers[slot]
            worker_main(multiprocessing.connection.Connection(fd), index, cache_dir, cpu)

        return worker

    zygote_main(prepare, len(workers), fds=[fd for fd, _, _ in workers], report=report)


class _Zygote:
    """The process that forked some of the workers (`fork_workers`), and their pids."""

    def __init__(self, process: subprocess.Popen, report):
        self.process, self.report = process, report  # `report`: the pipe of its pids
        self.pids: dict[int, int] = {}

    def pid(self, slot: int) -> int | None:
        """The pid of the worker in `slot` (read from the zygote's report, which comes as
        soon as it has forked them); None if the zygote died first."""
        while slot not in self.pids and not self.report.closed:
            line = self.report.readline()
            if not line:
                return None
            worker, pid = line.split()
            self.pids[int(worker)] = int(pid)
        return self.pids.get(slot)

    def end(self, kill: bool = False) -> None:
        """Close its stdin, at which it kills the workers still alive and exits; wait for
        that (`kill`: do not wait), else kill it (its workers die with it:
        `die_with_parent`). The pids it reported stay known."""
        try:
            self.process.stdin.close()
        except OSError:
            pass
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

    def __init__(self, zygote: _Zygote, slot: int):
        self.zygote, self.slot = zygote, slot

    def _alive(self) -> bool:
        """Whether the worker's pid is still the worker: a live child of the zygote (a pid
        is free for reuse once the zygote has reaped it)."""
        pid = self.zygote.pid(self.slot)
        return pid is not None and parent_pid(pid) == self.zygote.process.pid

    def kill(self) -> None:
        if self._alive():
            try:
                os.kill(self.zygote.pid(self.slot), signal.SIGKILL)
            except ProcessLookupError:
                pass

    def wait(self, timeout: float | None = None) -> None:
        """Until the worker is gone (the zygote reaps its children within `POLL`)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while self._alive():
            if deadline is not None and time.monotonic() > deadline:
                raise subprocess.TimeoutExpired(f"worker {self.slot}", timeout)
            time.sleep(0.005)


class _Worker:
    """A worker process as the coordinator sees it."""

    def __init__(self, index, process: subprocess.Popen | _Forked, connection):
        self.index, self.process, self.connection = index, process, connection
        self.ready = False
        self.in_flight = 0  # segments sent, not yet answered
        self.finishing = False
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


class _Run:
    """One `WorkerPool.run`: segments dealt to the workers as they take them, what comes
    back yielded, failures handed to the failure policy (`executors.Recovery`)."""

    def __init__(self, pool: WorkerPool, spec: SessionSpec, segments: Iterable[Segment]):
        self.pool, self.spec = pool, spec
        self.recovery = Recovery(spec, segments)
        self.started = time.perf_counter()
        self.finished: set[int] = set()  # workers whose slots ran to their end
        self.isolating: int | None = None  # the worker solving a segment alone
        # A solve not compiled on this machine yet is compiled by the first worker to ask
        # for it while the others wait for it (`compiled.exported`), then load it.
        pool.spec = spec  # what a replacement worker opens
        for worker in self.workers.values():
            worker.finishing = False
            worker.in_flight = 0
            if worker.spec != spec:  # not opened at spawn (or by the previous run)
                worker.open(spec)
        # Workers open on `spec` since an earlier run are ready already: no "ready" will
        # come from them to start the dealing (a design study's iterations, one run each).
        ready = any(w.ready for w in self.workers.values())
        self.first_ready: float | None = self.started if ready else None
        self.holding = True  # the first segments wait for every worker (READY_WAIT)

    @property
    def workers(self) -> dict[int, _Worker]:
        return self.pool.workers  # live: a dead worker's replacement takes its place

    def __iter__(self) -> Iterator[Rows]:
        while len(self.finished) < len(self.workers) or self.recovery.suspects \
                or self.isolating is not None:  # fmt: skip
            if len(self.finished) == len(self.workers) and self.isolating is None:
                self._isolate(self.recovery.next_alone())
                continue
            self._start_dealing()
            for worker, message in self._messages():
                if (rows := self._handle(worker, message)) is not None:
                    yield rows
            self._feed_idle()

    def _feed(self, worker: _Worker, most: int = IN_FLIGHT) -> None:
        """Send `worker` segments while it has room for them (at most `most`), or ask it
        to finish once there are none."""
        if self.holding:
            return
        for _ in range(most):
            if not (worker.ready and not worker.finishing and worker.in_flight <= AHEAD):
                return
            segment = self.recovery.next()
            if segment is None:
                if worker.in_flight == 0:
                    worker.finishing = True
                    worker.send(("finish", worker.epoch))
                return
            self.recovery.give(worker.index, segment)
            worker.send(("solve", worker.epoch, segment))
            worker.in_flight += 1

    def _start_dealing(self) -> None:
        """Once every worker is ready (or READY_WAIT after the first), deal the first
        segments, one each in turn: the first segments are the most expensive."""
        if not (self.holding and self.first_ready is not None):
            return
        waited = time.perf_counter() - self.first_ready
        if not (all(w.ready for w in self.workers.values()) or waited > READY_WAIT):
            return
        self.holding = False
        self.pool.first_dealt = time.perf_counter()
        for _ in range(IN_FLIGHT):
            for worker in self.workers.values():
                self._feed(worker, most=1)

    def _isolate(self, segment: Segment) -> None:
        """Every worker has finished: `segment` alone, on one of them."""
        worker = self.workers[min(self.workers)]
        self.recovery.give(worker.index, segment, alone=True)
        worker.send(("alone", worker.epoch, segment))
        worker.in_flight += 1
        self.isolating = worker.index

    def _messages(self) -> Iterator[tuple[_Worker, tuple | None]]:
        """The workers' answers as they come (None: the worker died)."""
        live = {w.connection: w for w in self.workers.values()}
        timeout = None
        if self.holding and self.first_ready is not None:
            timeout = max(0.0, READY_WAIT - (time.perf_counter() - self.first_ready))
        for handle in multiprocessing.connection.wait(list(live), timeout):
            worker = live[handle]
            try:
                yield worker, worker.connection.recv()
            except (EOFError, OSError):  # the socket closed: the worker died
                yield worker, None

    def _handle(self, worker: _Worker, message: tuple | None) -> Rows | None:
        """Act on one answer of `worker`; the rows to yield, if any."""
        if message is None:
            rows = self._lost(worker)
            self.pool._replace(worker)  # it opens `spec`
            return rows
        kind = message[0]
        if kind in ("rows", "finished", "error") and message[1] != worker.epoch:
            return None  # an answer from before a "fresh": its members went elsewhere
        if kind == "ready":
            worker.ready = True
            worker.solves = message[2]
            self.first_ready = self.first_ready or time.perf_counter()
            self.pool.ready_seconds.append(time.perf_counter() - worker.started)
            self._feed(worker)
            return None
        if kind == "error":
            # The worker's slots are suspect: start them empty, solve its members again;
            # what it answers to the requests sent before is dropped.
            worker.in_flight = 0
            worker.finishing = False
            worker.epoch += 1
            rows = self._lost(worker, error=f"worker {worker.index}: {message[2]}")
            worker.fresh()
            return rows
        rows = self._returned(worker, message[2])
        if kind == "rows":
            worker.in_flight -= 1
            if self.isolating == worker.index:
                self.isolating = None
        else:  # "finished": its slots ran to their end
            if self.recovery.holds(worker.index):  # nothing should be left
                self.recovery.lost(worker.index)
            if not self.recovery.again:
                self.finished.add(worker.index)
                return rows
            worker.finishing = False
        self._feed(worker)
        return rows

    def _returned(self, worker: _Worker, rows: Rows) -> Rows:
        worker.members += len(rows)
        worker.busy += rows.seconds
        worker.last = time.perf_counter() - self.started
        return self.recovery.returned(worker.index, rows)

    def _lost(self, worker: _Worker, error: str | None = None) -> Rows | None:
        """`worker` lost what it held (it died, or its solve raised): the failure policy's
        to place; the row of a member that failed alone, if that was one."""
        self.finished.discard(worker.index)
        if self.isolating == worker.index:
            self.isolating = None
        return self.recovery.lost(worker.index, error=error)

    def _feed_idle(self) -> None:
        """Members given back by a failure go to whoever has finished."""
        for worker in self.workers.values():
            if worker.index in self.finished and self.recovery.again:
                self.finished.discard(worker.index)
                worker.finishing = False
                self._feed(worker)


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
        return [sys.executable, "-m", "lugre_jax.execution.workers", *args]

    def _socket(self) -> tuple[int, socket.socket, socket.socket, int | None]:
        """The next worker's index, both ends of its socket, and its core (if pinned)."""
        index = self._next_index
        self._next_index += 1
        ours, theirs = socket.socketpair()
        cpu = core_of(index, self.size) if self.pin else None
        return index, ours, theirs, cpu

    def _start(self, command: list[str], fds: list[int], stdin=subprocess.DEVNULL):
        with interrupts.children():  # Ctrl-C is the coordinator's: it stops the workers
            return subprocess.Popen(command, env={**os.environ, **worker_environment()},
                                    pass_fds=fds, stdin=stdin)  # fmt: skip

    def _register(self, index: int, process, ours: socket.socket) -> _Worker:
        connection = multiprocessing.connection.Connection(ours.detach())
        worker = _Worker(index, process, connection)
        self.workers[index] = worker
        if self.spec is not None:
            worker.open(self.spec)
        return worker

    def _fork(self, workers: int) -> None:
        """`workers` workers forked by one zygote (`python -m lugre_jax.execution.workers
        --fork CACHE_DIR REPORT_FD FD:INDEX:CPU...`)."""
        ends = [self._socket() for _ in range(workers)]
        where = [f"{theirs.fileno()}:{index}:{'' if cpu is None else cpu}"
                 for index, _, theirs, cpu in ends]  # fmt: skip
        report, theirs_report = os.pipe()
        fds = [theirs_report] + [theirs.fileno() for _, _, theirs, _ in ends]
        # Its stdin is a pipe of ours: it ends, with any worker still alive, when we close
        # it (`_Zygote.end`) or die.
        process = self._start(self._command("--fork", self.cache_dir or "",
                                            str(theirs_report), *where), fds,
                              stdin=subprocess.PIPE)  # fmt: skip
        os.close(theirs_report)
        self._zygote = _Zygote(process, os.fdopen(report))
        for slot, (index, ours, theirs, _) in enumerate(ends):
            theirs.close()
            self._register(index, _Forked(self._zygote, slot), ours)

    def _spawn(self) -> _Worker:
        """A worker process of its own (`python -m lugre_jax.execution.workers FD INDEX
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
        yield from _Run(self, spec, segments)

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

    def alive(self) -> bool:
        """Whether the pool is open and every worker of it still runs (a pool kept between
        sweeps is checked before each: `warm.py`)."""
        return not self._closed and all(
            w.process._alive() if isinstance(w.process, _Forked) else w.process.poll() is None
            for w in self.workers.values())  # fmt: skip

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
    """`python -m lugre_jax.execution.workers FD INDEX CACHE_DIR CPU`, one worker, or
    `... --fork CACHE_DIR REPORT_FD FD:INDEX:CPU...`, a zygote (`WorkerPool` runs them)."""
    argv = sys.argv[1:] if argv is None else argv
    if argv[0] == "--fork":
        workers = [(int(fd), int(index), int(cpu) if cpu else None)
                   for fd, index, cpu in (spec.split(":") for spec in argv[3:])]  # fmt: skip
        fork_workers(argv[1] or None, int(argv[2]), workers)
        return
    fd, index, cache_dir, cpu = argv
    connection = multiprocessing.connection.Connection(int(fd))
    worker_main(connection, int(index), cache_dir or None, int(cpu) if cpu else None)


if __name__ == "__main__":
    main()
