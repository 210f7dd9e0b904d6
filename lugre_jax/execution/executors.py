"""Where a sweep's segments are solved: in this process, in local worker processes
(`workers.py`), or on a Dask cluster (`dask_executor.py`). All three take a `SessionSpec`
and an iterable of segments, and yield `Rows` as members finish, each member once.

A failure stays with its members, by one policy for all three (`Recovery`): when a solve
raises, or a worker process dies (the OOM killer, SIGKILL), the members it held and had
not returned are solved again as usual; members caught in a second failure are solved
alone (a fresh session, nothing else running), in halves of halves until the member that
fails alone is found; it gets status `solver_failed`, and every other member is
unaffected. A solve that fails `MAX_ERRORS_IN_A_ROW` times in a row, whatever it is
given, fails the sweep (`SweepFailed`).
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable, Iterable, Iterator
from typing import Any, Protocol

import numpy as np

from . import faults
from .session import Rows, Session, SessionSpec, failed_rows

FAILURES_BEFORE_ISOLATION = 2
MAX_ERRORS_IN_A_ROW = 3  # a solve that fails whatever it is given is not the members' fault


class SweepFailed(RuntimeError):
    """The sweep cannot go on (workers keep dying, or the solve keeps failing); the
    members finished so far are saved, and `--resume` continues."""


@dataclasses.dataclass(frozen=True)
class Segment:
    """Members to solve: their ids and the values of the varied parameters."""

    member: np.ndarray  # int64 ids
    values: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.member)

    def take(self, mask: np.ndarray) -> Segment:
        return Segment(self.member[mask], {k: v[mask] for k, v in self.values.items()})


# Segments a worker (a Dask worker's thread) holds at once: the one it solves and the next,
# so that it never waits for the coordinator between two.
IN_FLIGHT = 2


class Executor(Protocol):
    # perf_counter() when the last `run` gave out its first segment, for executors whose
    # workers start with it (the worker pool: they start at once, and are waited for):
    # the sweep counts the wait as start-up, not solve. None (or absent): at once.
    first_dealt: float | None

    def run(self, spec: SessionSpec, segments: Iterable[Segment]) -> Iterator[Rows]: ...

    def close(self) -> None: ...

    def terminate(self) -> None: ...

    def describe(self) -> dict[str, Any]: ...


class Recovery:
    """The failure policy of every executor (see the module docstring): who holds which
    members, and what becomes of the members of a failure.

    An executor takes its segments from `next` (members given back first, then
    `segments`), records whom it gives each to (`give`) and what comes back (`returned`),
    and reports each failure of a holder (`lost`). Once nothing else runs, it solves the
    segments of `next_alone` one at a time, each in a fresh session run to its end, given
    with `alone=True`. A holder is whatever the executor names: a worker, a Dask task.
    """

    def __init__(self, spec: SessionSpec, segments: Iterable[Segment]):
        self.spec = spec
        self.source = iter(segments)
        self.held: dict[Any, dict[int, tuple[Segment, int]]] = collections.defaultdict(dict)
        self.alone: set = set()  # the holders solving a segment alone
        self.failures: collections.Counter = collections.Counter()  # per member
        self.again: collections.deque[Segment] = collections.deque()
        self.suspects: collections.deque[Segment] = collections.deque()
        self.errors = 0  # solves that raised since rows last came back
        self.largest = 1  # the largest segment given: what a solve takes at once

    def next(self) -> Segment | None:
        """The next segment to solve as usual; None once there is none (there may still
        be some to solve alone: `next_alone`)."""
        return self.again.popleft() if self.again else next(self.source, None)

    def next_alone(self) -> Segment | None:
        """The next segment to solve alone, or None."""
        return self.suspects.popleft() if self.suspects else None

    def give(self, holder, segment: Segment, alone: bool = False) -> None:
        self.largest = max(self.largest, len(segment))
        if alone:
            self.alone.add(holder)
        for i, m in enumerate(segment.member.tolist()):
            self.held[holder][m] = (segment, i)

    def holds(self, holder) -> bool:
        return bool(self.held.get(holder))

    def returned(self, holder, rows: Rows) -> Rows:
        """`rows` came back from `holder`: release them, with their varied parameters."""
        self.errors = 0
        held = self.held[holder]
        places = [held.pop(m) for m in rows.columns["member"].tolist()]
        if places:
            names = places[0][0].values
            rows.values = {k: np.asarray([s.values[k][i] for s, i in places]) for k in names}
        if not held:  # a Dask task's key is not used again
            del self.held[holder]
            self.alone.discard(holder)
        return rows

    def lost(self, holder, *, error: str | None = None, retried: bool = False) -> Rows | None:
        """`holder` lost the members it held: its solve raised (`error`: what it said) or
        it died. They are solved again (members caught twice, or `retried` already by the
        executor's own means, alone); a part solved alone is halved; a member that failed
        alone is returned, as a row of its own with status `solver_failed`.

        **Raises:** `SweepFailed` when solves have raised `MAX_ERRORS_IN_A_ROW` times in a
        row, none of them alone.
        """
        alone = holder in self.alone
        self.alone.discard(holder)
        segment = self._take_back(holder)
        if error is not None and not alone:
            self.errors += 1
            if self.errors >= MAX_ERRORS_IN_A_ROW:
                raise SweepFailed(f"the solve failed {self.errors} times in a row, last: "
                                  f"{error}")  # fmt: skip
        if segment is None:
            return None
        if alone:
            if len(segment) == 1:
                return failed(self.spec, segment)
            half = np.arange(len(segment)) < len(segment) // 2
            self.suspects.extendleft([segment.take(~half), segment.take(half)])
            return None
        for m in segment.member.tolist():
            self.failures[m] += FAILURES_BEFORE_ISOLATION if retried else 1
        suspect = np.asarray([self.failures[m] >= FAILURES_BEFORE_ISOLATION
                              for m in segment.member.tolist()], bool)  # fmt: skip
        self.again.extend(self._parts(segment.take(~suspect)))
        self.suspects.extend(self._parts(segment.take(suspect)))
        return None

    def _take_back(self, holder) -> Segment | None:
        """The members `holder` held, as one segment (None: none)."""
        lost = self.held.pop(holder, {})
        if not lost:
            return None
        members = np.fromiter(lost, np.int64, len(lost))
        first = next(iter(lost.values()))[0]
        values = {k: np.asarray([lost[m][0].values[k][lost[m][1]] for m in members.tolist()])
                  for k in first.values}  # fmt: skip
        return Segment(members, values)

    def _parts(self, segment: Segment) -> list[Segment]:
        """`segment` in parts no larger than the segments given."""
        return [segment.take(np.arange(len(segment)) // self.largest == k)
                for k in range(-(-len(segment) // self.largest))]  # fmt: skip


class InProcess:
    """Solve every segment in this process, one after another (no start-up cost).

    `new_session`: how it opens a session (default: `faults.session_factory()`, asked
    now: a `Session`, or one that meets the faults this process's environment asks for).
    """

    first_dealt = None

    def __init__(self, new_session: Callable[[SessionSpec], Session] | None = None):
        self.sessions: dict[SessionSpec, Session] = {}
        self.new_session = new_session or faults.session_factory()

    def _session(self, spec: SessionSpec, fresh: bool = False) -> Session:
        if fresh or spec not in self.sessions:
            self.sessions[spec] = self.new_session(spec)
        return self.sessions[spec]

    def run(self, spec: SessionSpec, segments: Iterable[Segment]) -> Iterator[Rows]:
        recovery = Recovery(spec, segments)
        session = self._session(spec)
        while True:
            segment = recovery.next()
            try:
                if segment is None:  # nothing more to take: run the slots to their end
                    rows = session.finish()
                else:
                    recovery.give("here", segment)
                    rows = session.solve(segment.member, segment.values)
            except Exception as exc:
                recovery.lost("here", error=f"{type(exc).__name__}: {exc}")
                session = self._session(spec, fresh=True)
                continue
            yield recovery.returned("here", rows)
            if segment is None and not recovery.again:
                break
        while (segment := recovery.next_alone()) is not None:
            recovery.give("here", segment, alone=True)
            try:
                rows = self.new_session(spec).solve_whole(segment.member, segment.values)
            except Exception:  # noqa: BLE001 - the policy's to handle: halved, or its status
                if (rows := recovery.lost("here")) is not None:
                    yield rows
                continue
            yield recovery.returned("here", rows)

    def close(self):
        pass

    def terminate(self):
        pass

    def describe(self):
        return {"kind": "in-process", "workers": 1}


def failed(spec: SessionSpec, segment: Segment) -> Rows:
    """Rows of members that could not be solved (status `solver_failed`), with values."""
    return failed_rows(spec, segment.member).take_values(segment)
