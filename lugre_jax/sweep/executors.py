"""Where a sweep's segments are solved: in this process, in local worker processes
(`workers.py`), or on a Dask cluster (`dask_executor.py`). All three take a `SessionSpec`
and an iterable of segments, and yield `Rows` as members finish, each member once.

A failure stays with its members: when a segment raises, or a worker process dies (the
OOM killer, SIGKILL), the members it held and had not returned are solved again; a member
caught in two such failures is solved alone, and if it fails alone too it gets status
`solver_failed`, while every other member is unaffected.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Iterable, Iterator
from typing import Any, Protocol

import numpy as np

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


class Ledger:
    """Who holds which members, and how often each member was caught in a failure."""

    def __init__(self):
        self.held: dict[Any, dict[int, tuple[Segment, int]]] = collections.defaultdict(dict)
        self.failures: collections.Counter = collections.Counter()
        self.largest = 1  # the largest segment given: what a solve takes at once

    def give(self, holder, segment: Segment) -> None:
        self.largest = max(self.largest, len(segment))
        for i, m in enumerate(segment.member.tolist()):
            self.held[holder][m] = (segment, i)

    def returned(self, holder, rows: Rows) -> None:
        """`rows` came back from `holder`: fill in their varied parameters, release them."""
        held = self.held[holder]
        places = [held.pop(m) for m in rows.columns["member"].tolist()]
        if places:
            names = places[0][0].values
            rows.values = {k: np.asarray([s.values[k][i] for s, i in places]) for k in names}

    def holds(self, holder) -> bool:
        return bool(self.held.get(holder))

    def fail(self, holder) -> tuple[list[Segment], list[Segment]]:
        """The members `holder` lost: (segments to solve again as usual, each no larger
        than those given; [the members to solve alone, one at a time], or [])."""
        lost = self.held.pop(holder, {})
        if not lost:
            return [], []
        members = np.fromiter(lost, np.int64, len(lost))
        first = next(iter(lost.values()))[0]
        values = {k: np.asarray([lost[m][0].values[k][lost[m][1]] for m in members.tolist()])
                  for k in first.values}  # fmt: skip
        segment = Segment(members, values)
        for m in members.tolist():
            self.failures[m] += 1
        alone = np.asarray([self.failures[m] >= FAILURES_BEFORE_ISOLATION
                            for m in members.tolist()], bool)  # fmt: skip
        again = segment.take(~alone)
        parts = [again.take(np.arange(len(again)) // self.largest == k)
                 for k in range(-(-len(again) // self.largest))]  # fmt: skip
        return parts, ([segment.take(alone)] if alone.any() else [])


class InProcess:
    """Solve every segment in this process, one after another (no start-up cost)."""

    first_dealt = None

    def __init__(self):
        self.sessions: dict[SessionSpec, Session] = {}

    def _session(self, spec: SessionSpec, fresh: bool = False) -> Session:
        if fresh or spec not in self.sessions:
            self.sessions[spec] = Session(spec)
        return self.sessions[spec]

    def run(self, spec: SessionSpec, segments: Iterable[Segment]) -> Iterator[Rows]:
        ledger, pending, alone = Ledger(), collections.deque(), collections.deque()
        source = iter(segments)
        session = self._session(spec)
        errors = 0
        while True:
            segment = pending.popleft() if pending else next(source, None)
            try:
                if segment is None:  # nothing more to take: run the slots to their end
                    rows = session.finish()
                else:
                    ledger.give("here", segment)
                    rows = session.solve(segment.member, segment.values)
            except Exception as exc:
                errors += 1
                if errors >= MAX_ERRORS_IN_A_ROW:
                    raise SweepFailed(f"the solve failed {errors} times in a row, last: "
                                       f"{type(exc).__name__}: {exc}") from exc  # fmt: skip
                again, lone = ledger.fail("here")
                pending.extend(again)
                alone.extend(lone)
                session = self._session(spec, fresh=True)
                continue
            errors = 0
            ledger.returned("here", rows)
            yield rows
            if segment is None and not pending:
                break
        for segment in alone:
            for i in range(len(segment)):
                yield solve_alone(self._session(spec, fresh=True), spec,
                                  segment.take(np.arange(len(segment)) == i))  # fmt: skip

    def close(self):
        pass

    def terminate(self):
        pass

    def describe(self):
        return {"kind": "in-process", "workers": 1}


def failed(spec: SessionSpec, segment: Segment) -> Rows:
    """Rows of members that could not be solved (status `solver_failed`), with values."""
    return failed_rows(spec, segment.member).take_values(segment)


def solve_alone(session: Session, spec: SessionSpec, segment: Segment) -> Rows:
    """One member in a fresh session, run to its end; its failure is its own status."""
    try:
        rows = Rows.concatenate([session.solve(segment.member, segment.values),
                                 session.finish()])  # fmt: skip
    except Exception:  # noqa: BLE001 - failed alone: this member's own status
        return failed(spec, segment)
    return rows.take_values(segment)
