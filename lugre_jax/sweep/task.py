"""Chunk → rows: the pure, picklable unit of work that executors run (locally or on Dask)."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..model.params import Params
from ..solver.batch import stack
from ..solver.settings import SolverSettings
from ..solver.status import Status


@dataclasses.dataclass(frozen=True)
class ChunkTask:
    """Everything a worker needs to solve one chunk; plain data, so it pickles anywhere."""

    name: str
    members: np.ndarray  # member ids
    values: dict[str, np.ndarray]  # varied parameter → values
    base: dict[str, float]  # the other parameters
    settings: SolverSettings
    size: int  # padded size: every chunk of a config has the same shape → one compile
    sensitivity: tuple[tuple[str, ...], tuple[str, ...]] | None = None  # (metrics, wrt)


@dataclasses.dataclass(frozen=True)
class ChunkResult:
    name: str
    columns: dict[str, np.ndarray]  # member, metrics, status (int codes), num_steps
    seconds: float  # wall time of the solve in the worker (includes a first compile)


def solve_chunk(task: ChunkTask) -> ChunkResult:
    """Solve one chunk; every member gets its own status (never raises on solver failure).

    Should a batch raise (an equinox runtime check, when those are on), the members are
    solved in halves, down to the member that fails, which gets status `solver_failed`.
    """
    start = time.perf_counter()
    base = Params.from_mapping(task.base)
    columns = {"member": np.asarray(task.members, dtype=np.int64)}
    columns.update(_solve_rows(task, base, np.arange(len(task.members))))
    return ChunkResult(task.name, columns, time.perf_counter() - start)


def worth_solving_here(task: ChunkTask) -> bool:
    """Whether the process that runs a sweep should solve `task` while its workers start:
    its compiled solve is loaded here already, or this process exports what it compiles
    (then the workers load that instead of each compiling its own, and a solve exported
    before is only loaded here)."""
    from ..solver.compiled import batch_solver_loaded, exportable

    return exportable() or batch_solver_loaded(task.settings, task.size, task.sensitivity)


def _solve_rows(task: ChunkTask, base: Params, rows: np.ndarray) -> dict[str, np.ndarray]:
    import jax

    from ..solver.compiled import batch_solver

    count = len(rows)
    pad = task.size - count
    # Pad with copies of the last member: valid parameters, results dropped below.
    values = {k: np.concatenate([v[rows], np.repeat(v[rows][-1:], pad)])
              for k, v in task.values.items()}  # fmt: skip
    batch = stack(values, base).as_dict()
    solver = batch_solver(task.settings, task.size, task.sensitivity)
    try:
        out = jax.device_get(solver(batch))
    except Exception:  # noqa: BLE001 - isolate the failing member instead of losing all
        if count == 1:
            return _failed_row(task, base)
        half = count // 2
        first = _solve_rows(task, base, rows[:half])
        second = _solve_rows(task, base, rows[half:])
        return {k: np.concatenate([first[k], second[k]]) for k in first}
    return {k: np.asarray(v)[:count] for k, v in out.items()}


def _failed_row(task: ChunkTask, base: Params) -> dict[str, np.ndarray]:
    import jax

    from ..solver.compiled import batch_solver

    # The shape of a row, from a member known to be solvable (Table 1 with the base).
    probe = stack({k: np.repeat(np.asarray([getattr(base, k)]), task.size)
                   for k in task.values}, base).as_dict()  # fmt: skip
    out = jax.device_get(batch_solver(task.settings, task.size, task.sensitivity)(probe))
    row = {}
    for key, value in out.items():
        value = np.asarray(value)[:1]
        if key == "status":
            row[key] = np.full(1, Status.SOLVER_FAILED, dtype=value.dtype)
        elif value.dtype == bool:
            row[key] = np.zeros(1, dtype=bool)
        elif np.issubdtype(value.dtype, np.integer):
            row[key] = np.zeros(1, dtype=value.dtype)
        else:
            row[key] = np.full(1, np.nan)
    return row
