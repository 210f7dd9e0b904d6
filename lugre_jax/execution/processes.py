"""The operating system's side of the worker processes: a core each, death with the
parent, /proc, and the one zygote that forks the workers of the pool (`workers.py`) and of
`local:N` (`dask_local.py`).

A zygote is a process that imports what a worker needs once, then forks the workers from
there: on a machine of few cores the imports (JAX's above all) are most of a worker's
start-up, and a fork pays them once for all. Forking is safe because nothing has started
a thread yet: JAX starts its backend at the first computation, in each worker.

This module imports only the standard library: the sweep's process imports it before
anything else, and so does each zygote.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

MAX_RESPAWNS = 8  # per run: a machine that keeps killing workers is not worth fighting
POLL = 0.05  # s: how often a zygote looks for a dead worker (the time to replace one)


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


def usable_cpus() -> list[int]:
    """The cores this process may run on, in order; empty where the OS does not say."""
    return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []


def core_of(index: int, workers: int) -> int | None:
    """The core that worker `index` of `workers` is pinned to: one each, where this process
    may run on enough of them; None (unpinned) otherwise."""
    cpus = usable_cpus()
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


def zygote_main(prepare: Callable[[], Callable[[int, int], None] | None], count: int, *,
                fds: Sequence[int] = (), respawns: int = 0,
                report: int | None = None) -> NoReturn:  # fmt: skip
    """Be a zygote: import what the workers need, fork `count` of them, and end when stdin
    closes (the parent's end, or its death), killing those still alive, or when the last
    has ended.

    - `prepare`: imports what a worker needs (and reads what it must know from stdin);
      returns the worker, `worker(slot, number)` for slot 0 to `count - 1` (`number`:
      how many were forked before it), or None for no workers at all.
    - `fds`: each slot's end of its socket, if any: its worker keeps only its own, and the
      zygote closes each once forked, so that a worker's death closes its socket.
    - `respawns`: how many dead workers to fork again in all (none where a worker owns a
      socket: it cannot be given again).
    - `report`: a pipe to write "slot pid" lines to, once all are forked.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    die_with_parent()
    worker = prepare()
    if worker is None:
        os._exit(0)
    children: dict[int, int] = {}  # pid → slot
    forked = 0

    def fork(slot: int) -> None:
        nonlocal forked
        number, forked = forked, forked + 1
        pid = os.fork()
        if pid == 0:
            code = 1
            try:
                # The later slots' ends (the zygote has closed the earlier ones: their
                # numbers may be another file's by now) and the report: not this worker's.
                for fd in [*fds[slot + 1 :], *([] if report is None else [report])]:
                    os.close(fd)
                worker(slot, number)
                code = 0
            finally:
                os._exit(code)
        children[pid] = slot
        if fds:
            os.close(fds[slot])

    for slot in range(count):
        fork(slot)
    if report is not None:
        with os.fdopen(report, "w") as pipe:
            pipe.write("".join(f"{slot} {pid}\n" for pid, slot in children.items()))
    stdin = sys.stdin.fileno()
    while children:
        readable, _, _ = select.select([stdin], [], [], POLL)
        if readable and not os.read(stdin, 4096):
            break  # the parent is done (or dead)
        while children:
            try:
                pid, _ = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                children.clear()
                break
            if pid == 0:
                break
            slot = children.pop(pid, None)
            if slot is not None and forked - count < respawns:
                fork(slot)
    for pid in children:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    for pid in children:
        with contextlib.suppress(ChildProcessError):
            os.waitpid(pid, 0)
    os._exit(0)
