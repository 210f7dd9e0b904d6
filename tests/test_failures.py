"""The one failure policy (`executors.Recovery`): what becomes of the members of a solve
that raised or a worker that died, in every executor. The pool's and Dask's are tested
with real processes killed in tests/test_sweep.py and tests/test_dask.py; here the policy
itself, and the in-process executor, whose failures are solves that raise."""

import numpy as np
import pandas as pd
import pytest
from test_sweep import SMALL, write

from lugre_jax import SolverSettings
from lugre_jax.execution import faults
from lugre_jax.execution.executors import (
    FAILURES_BEFORE_ISOLATION,
    MAX_ERRORS_IN_A_ROW,
    InProcess,
    Recovery,
    Segment,
    SweepFailed,
)
from lugre_jax.execution.session import Rows, SessionSpec
from lugre_jax.solver.status import Status
from lugre_jax.sweep.config import load_config
from lugre_jax.sweep.engine import run_sweep

SPEC = SessionSpec(SolverSettings(t1=1.0), base=())


def segment(*members: int) -> Segment:
    member = np.asarray(members, np.int64)
    return Segment(member, {"m": 50.0 + member})


def rows_of(seg: Segment) -> Rows:
    return Rows({"member": seg.member.copy(), "v_plateau": np.zeros(len(seg))})


def test_lost_members_are_solved_again_then_alone():
    recovery = Recovery(SPEC, [segment(0, 1, 2, 3), segment(4, 5)])
    first = recovery.next()
    recovery.give("w", first)
    assert recovery.lost("w", error="RuntimeError: boom") is None
    again = recovery.next()  # given back first, before the rest of the queue
    assert again.member.tolist() == [0, 1, 2, 3] and not recovery.suspects
    recovery.give("w", again)
    recovery.lost("w")  # a second failure (a death): these members are suspects now
    assert FAILURES_BEFORE_ISOLATION == 2 and not recovery.again
    assert recovery.next().member.tolist() == [4, 5]  # the queue goes on
    (suspect,) = recovery.suspects
    assert suspect.member.tolist() == [0, 1, 2, 3]
    np.testing.assert_array_equal(suspect.values["m"], 50.0 + suspect.member)


def test_a_part_that_fails_alone_is_halved_down_to_the_member():
    """Bisection: only the member that fails alone gets status solver_failed, with its
    own varied values; the others of its part come back as solved."""
    recovery = Recovery(SPEC, [])
    recovery.suspects.append(segment(0, 1, 2, 3))
    culprit, returned, failed = 2, [], []
    while (part := recovery.next_alone()) is not None:
        recovery.give("w", part, alone=True)
        if culprit in part.member:
            if (rows := recovery.lost("w", error="RuntimeError: boom")) is not None:
                failed.append(rows)
        else:
            returned.append(recovery.returned("w", rows_of(part)))
    assert sorted(m for r in returned for m in r.columns["member"].tolist()) == [0, 1, 3]
    (row,) = failed
    assert row.columns["member"].tolist() == [culprit]
    assert row.columns["status"].tolist() == [int(Status.SOLVER_FAILED)]
    assert np.isnan(row.columns["v_plateau"]).all() and row.values["m"].tolist() == [52.0]
    assert recovery.errors == 0  # failures alone are the members', not the solve's


def test_a_segment_the_executor_retried_is_solved_alone_at_once():
    """Dask's scheduler reruns a task whose worker died before it gives up on it
    (`KilledWorker`): that was the retry."""
    recovery = Recovery(SPEC, [segment(0, 1)])
    recovery.give("task", recovery.next())
    recovery.lost("task", retried=True)
    assert not recovery.again and [s.member.tolist() for s in recovery.suspects] == [[0, 1]]


def test_a_solve_that_keeps_raising_fails_the_sweep():
    recovery = Recovery(SPEC, [segment(i) for i in range(10)])
    with pytest.raises(SweepFailed, match=f"{MAX_ERRORS_IN_A_ROW} times in a row"):
        for _ in range(MAX_ERRORS_IN_A_ROW):
            recovery.give("w", recovery.next())
            recovery.lost("w", error="RuntimeError: broken")


def test_rows_between_errors_reset_the_count():
    recovery = Recovery(SPEC, [segment(i) for i in range(10)])
    for _ in range(2 * MAX_ERRORS_IN_A_ROW):
        recovery.give("w", recovery.next())
        recovery.lost("w", error="RuntimeError: now and then")
        ok = recovery.next()
        recovery.give("w", ok)
        recovery.returned("w", rows_of(ok))


def test_returned_rows_get_the_values_they_were_given_with():
    recovery = Recovery(SPEC, [])
    recovery.give("w", segment(3, 4))
    recovery.give("w", segment(7))
    rows = recovery.returned("w", rows_of(segment(7, 3)))  # in any order, across segments
    assert rows.values["m"].tolist() == [57.0, 53.0]
    assert recovery.holds("w")  # member 4 still in its slots
    recovery.returned("w", rows_of(segment(4)))
    assert not recovery.holds("w")


@pytest.fixture(scope="module")
def config(tmp_path_factory):
    """tests/test_sweep.py's small sweep through 8 slots, 3 members a segment: a failure
    catches members of several segments."""
    path = write(tmp_path_factory.mktemp("cfg"), SMALL)
    return load_config(path, {"execution.width": 8, "execution.segment": 3})


@pytest.fixture(scope="module")
def reference(config, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    return run_sweep(config, out, executor=InProcess(), progress=False).table


def test_a_member_whose_solve_always_raises_fails_alone(config, reference, tmp_path,
                                                        monkeypatch):  # fmt: skip
    """In this process: the member's row is solver_failed and NaN, every other row is the
    same, to the bit, as in a sweep without the failure."""
    monkeypatch.setenv(faults.RAISE_ON_MEMBER, "5")
    table = run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False).table
    assert list(table["member"]) == list(range(24))
    assert table.loc[5, "status"] == "solver_failed" and np.isnan(table.loc[5, "v_plateau"])
    pd.testing.assert_frame_equal(table.drop(index=5), reference.drop(index=5),
                                  check_exact=True)  # fmt: skip


def test_a_solve_that_raises_once_loses_nothing(config, reference, tmp_path, monkeypatch):
    marker = tmp_path / "raised"
    monkeypatch.setenv(faults.RAISE_ON_MEMBER, f"0:{marker}")
    table = run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False).table
    assert marker.exists(), "no solve raised: nothing was tested"
    pd.testing.assert_frame_equal(table, reference, check_exact=True)


def test_no_fault_is_looked_for_unless_asked(config, tmp_path, monkeypatch):
    """The fault injection is a test's seam: without its variables, a sweep never reaches
    it (no check on the way of a segment)."""
    monkeypatch.delenv(faults.RAISE_ON_MEMBER, raising=False)
    monkeypatch.delenv(faults.KILL_ON_MEMBER, raising=False)
    calls = []
    monkeypatch.setattr(faults, "doom", calls.append)
    run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False)
    assert calls == []
