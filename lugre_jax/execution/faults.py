"""Fault injection for the tests of the failure policy (`executors.py`): a solve that
kills its process (SIGKILL, as the OOM killer would) or raises, on a chosen member.

Asked for in the environment, so that it reaches worker processes of every kind:
`LUGRE_JAX_TEST_KILL_ON_MEMBER=ID` kills every process about to solve member ID,
`ID:FILE` only the first, which creates FILE; `LUGRE_JAX_TEST_RAISE_ON_MEMBER` raises an
exception there instead. Whoever opens sessions (the in-process executor, a pool worker, a
Dask worker's task) asks `session_factory` once which class to open: `FaultySession`
where either is set, a plain `Session` elsewhere, so a sweep that asks for no faults never
checks for one. The session itself knows nothing of this module.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable

import numpy as np

from .session import Rows, Session, SessionSpec

KILL_ON_MEMBER = "LUGRE_JAX_TEST_KILL_ON_MEMBER"
RAISE_ON_MEMBER = "LUGRE_JAX_TEST_RAISE_ON_MEMBER"


def requested() -> bool:
    """Whether this process's environment asks for a fault."""
    return KILL_ON_MEMBER in os.environ or RAISE_ON_MEMBER in os.environ


def session_factory() -> Callable[[SessionSpec], Session]:
    """The class of session this process opens: `FaultySession` where its environment
    asks for a fault, `Session` elsewhere."""
    return FaultySession if requested() else Session


def doom(member: np.ndarray) -> None:
    """The faults asked for, for the members about to be solved."""
    for variable in (KILL_ON_MEMBER, RAISE_ON_MEMBER):
        doomed, _, marker = os.environ.get(variable, "-1").partition(":")
        if int(doomed) not in member:
            continue
        if marker:
            try:
                os.close(os.open(marker, os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                continue
        if variable == KILL_ON_MEMBER:
            os.kill(os.getpid(), signal.SIGKILL)
        raise RuntimeError(f"{variable}: failing on member {doomed}")


class FaultySession(Session):
    """A `Session` that meets the faults asked for before it takes its members."""

    def solve(self, member: np.ndarray, values: dict[str, np.ndarray]) -> Rows:
        doom(member)
        return super().solve(member, values)
