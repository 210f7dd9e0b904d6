"""What a worker runs: a `Session` solves the members it is given, segment by segment.

The unit of work of a sweep is a *segment*: member ids and their parameter values. A
session keeps its compiled solve and the slots of the continuous loop from one segment to
the next: the members still running at the end of a call carry over to the next one, so
no member waits for the slowest of its segment, and `finish()` runs the last ones to their
end. (The earlier engine, padded chunks of one `vmap`-ed `diffeqsolve` each, is gone from
the sweep; `lugre-jax bench` still measures it as a peer, docs/performance.md.)

Results come back as `Rows`: plain NumPy columns, one entry per finished member, with
the member ids, so any executor (in this process, worker processes, Dask) can carry them.
Who opens a session chooses its class (`faults.session_factory`): this module knows
nothing of fault injection.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from ..model.names import ALL_NAMES, DEFAULTS
from ..solver.settings import SolverSettings
from ..solver.slots import Layout
from ..solver.status import Status


@dataclasses.dataclass(frozen=True)
class SessionSpec:
    """Everything a worker needs to solve a sweep's members (plain, picklable data).

    - `settings`: the solver settings; `base`: the parameters every member shares;
    - `sensitivity`: None, or (metrics, wrt) for derivative columns;
    - `width`: the slots of the loop; `segment`: the most members handed over in one
      call; `lanes`: the slots finalized at once (`slots.Layout`);
    - `output`: None, or the trajectories to save: (grid times, variables, whether
      their sensitivities, the saved members' ids or None for all).
    """

    settings: SolverSettings
    base: tuple[tuple[str, float], ...]
    sensitivity: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    width: int = 256
    segment: int = 2048
    lanes: int = Layout.lanes
    output: tuple | None = None

    def saveat(self):
        """The slot loop's `SaveAt` for `output` (None without)."""
        if self.output is None:
            return None
        from ..solver.saveat import SaveAt, per_iteration

        times, variables, sensitivities, _ = self.output
        return SaveAt(variables, len(times), per_iteration(times, self.settings.dt_max),
                      sensitivities)  # fmt: skip

    def base_values(self) -> dict[str, float]:
        return {**DEFAULTS, **dict(self.base)}


@dataclasses.dataclass
class Rows:
    """Finished members: `columns` maps names to arrays of equal length (`member` first)."""

    columns: dict[str, np.ndarray]
    seconds: float = 0.0  # wall time spent solving them in the worker
    slot_steps: int = 0  # slots × iterations of the loop
    member_steps: int = 0  # the members' own steps
    # The varied parameters of these members, aligned with `columns` (filled in by the
    # executor, which knows the segments it handed out).
    values: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    # The saved trajectories among them: "member" (ids), then each saved variable and
    # derivative as a (members, grid times) array; None where none are saved.
    trajectories: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return len(self.columns["member"])

    def take_values(self, segment) -> Rows:
        """Fill in `values` from `segment` (whose members these rows are, in any order)."""
        where = {m: i for i, m in enumerate(segment.member.tolist())}
        index = np.asarray([where[m] for m in self.columns["member"].tolist()], dtype=np.int64)
        self.values = {k: np.asarray(v)[index] for k, v in segment.values.items()}
        return self

    @staticmethod
    def concatenate(parts: list[Rows]) -> Rows:
        parts = [p for p in parts if len(p)] or parts[:1]
        columns = {k: np.concatenate([p.columns[k] for p in parts]) for k in parts[0].columns}
        values = {k: np.concatenate([p.values[k] for p in parts]) for k in parts[0].values}
        saved = [p.trajectories for p in parts if p.trajectories is not None]
        trajectories = ({k: np.concatenate([t[k] for t in saved]) for k in saved[0]}
                        if saved else None)  # fmt: skip
        return Rows(columns, sum(p.seconds for p in parts), sum(p.slot_steps for p in parts),
                    sum(p.member_steps for p in parts), values, trajectories)  # fmt: skip


def full_columns(spec: SessionSpec, values: dict[str, np.ndarray], count: int):
    """Every parameter of `count` members: the varied `values`, the rest from the base."""
    base = spec.base_values()
    return {name: np.asarray(values[name], dtype=np.float64) if name in values
            else np.full(count, base[name]) for name in ALL_NAMES}  # fmt: skip


def failed_rows(spec: SessionSpec, member: np.ndarray, status: Status = Status.SOLVER_FAILED):
    """Rows for members that could not be solved: NaN metrics, the given status."""
    from ..solver.columns import derivative_name, metric_names

    n = len(member)
    columns = {"member": np.asarray(member, dtype=np.int64)}
    for name in metric_names(spec.settings):
        columns[name] = np.zeros(n, bool) if name == "settled" else np.full(n, np.nan)
    columns["status"] = np.full(n, int(status), np.int8)
    columns["num_steps"] = np.zeros(n, np.int64)
    if spec.sensitivity is not None:
        metrics, wrt = spec.sensitivity
        for m in metrics:
            for p in wrt:
                columns[derivative_name(m, p)] = np.full(n, np.nan)
    return Rows(columns)


def _undefined_as_nan(spec: SessionSpec, columns: dict[str, np.ndarray]) -> dict:
    """A derivative of a metric that is NaN (not reached: a gate, a plateau past the end
    of the stroke) is NaN too, not the zero tangent that the solve's `where` gives it."""
    if spec.sensitivity is None:
        return columns
    from ..solver.columns import derivative_name

    metrics, wrt = spec.sensitivity
    for m in metrics:
        undefined = np.isnan(np.asarray(columns[m], dtype=np.float64))
        for p in wrt:
            name = derivative_name(m, p)
            columns[name] = np.where(undefined, np.nan, columns[name])
    return columns


def _undefined_as_nan_trajectories(out: dict[str, np.ndarray], spec: SessionSpec) -> dict:
    """A derivative at a time the member never reached is NaN, as its value is."""
    if spec.sensitivity is None:
        return out
    from ..solver.columns import derivative_name

    for variable in spec.output[1]:
        for p in spec.sensitivity[1]:
            name = derivative_name(variable, p)
            if name in out:
                out[name] = np.where(np.isnan(out[variable]), np.nan, out[name])
    return out


def _typed(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The table's dtypes: settled bool, status int8, num_steps int64, the rest float64."""
    out = {}
    for name, value in columns.items():
        value = np.asarray(value)
        if name == "settled":
            out[name] = value.astype(bool)
        elif name == "status":
            out[name] = value.astype(np.int8)
        elif name in ("num_steps", "member"):
            out[name] = value.astype(np.int64)
        else:
            out[name] = value.astype(np.float64)
    return out


class Session:
    """Solves segments of members with one compiled solve (see the module docstring)."""

    def __init__(self, spec: SessionSpec):
        from ..solver import slots, slots_compiled

        self.spec = spec
        self.numbers = spec.settings.numbers()
        self.layout = slots.Layout(spec.settings.structure(), width=spec.width,
                                   queue=spec.segment, lanes=spec.lanes,
                                   sensitivity=spec.sensitivity,
                                   saveat=spec.saveat())  # fmt: skip
        self.solve_fn = slots_compiled.solver(self.layout)
        self.columns = slots.output_columns(self.layout)
        self.slots = slots.empty_slots(self.layout)
        self.tangents = (None if spec.sensitivity is None
                         else slots.zero_tangents(self.slots, self.layout))  # fmt: skip

    def solve(self, member: np.ndarray, values: dict[str, np.ndarray]) -> Rows:
        """Take the members `member` (ids) with the varied parameters `values`; return the
        members that finished meanwhile (not necessarily these)."""
        start = time.perf_counter()
        columns = full_columns(self.spec, values, len(member))
        rows = self._call(columns, np.asarray(member, np.int64), drain=False)
        rows.seconds = time.perf_counter() - start
        return rows

    def finish(self) -> Rows:
        """Run the members still in the slots to their end."""
        start = time.perf_counter()
        columns = full_columns(self.spec, {}, 0)
        rows = self._call(columns, np.zeros(0, np.int64), drain=True)
        rows.seconds = time.perf_counter() - start
        return rows

    def solve_whole(self, member: np.ndarray, values: dict[str, np.ndarray]) -> Rows:
        """Take the members `member` and run the slots to their end: these members' rows,
        and those of any the slots held before."""
        return Rows.concatenate([self.solve(member, values), self.finish()])

    def _call(self, columns, member, drain: bool) -> Rows:
        import jax

        from ..solver import slots

        queue = slots.make_queue(columns, member, self.layout)
        times = () if self.spec.output is None else (np.asarray(self.spec.output[0]),)
        if self.spec.sensitivity is None:
            self.slots, finished = self.solve_fn(self.slots, queue, self.numbers, drain,
                                                 *times)  # fmt: skip
        else:
            self.slots, self.tangents, finished = self.solve_fn(
                self.slots, self.tangents, queue, self.numbers, drain, *times
            )
        # Fetched whole and cut here: a slice of a device array by the count would be an
        # XLA computation of a new shape, compiled at (nearly) every call.
        values, ids, count, iterations, member_steps = jax.device_get(
            (finished.values, finished.member, finished.count, finished.iterations,
             finished.member_steps)
        )  # fmt: skip
        values, ids = values[:, : int(count)], ids[: int(count)]
        out = {"member": ids}
        out.update(zip(self.columns, values, strict=True))
        return Rows(_typed(_undefined_as_nan(self.spec, out)),
                    slot_steps=int(iterations) * self.spec.width,
                    member_steps=int(member_steps),
                    trajectories=self._trajectories(finished, ids))  # fmt: skip

    def _trajectories(self, finished, ids: np.ndarray) -> dict[str, np.ndarray] | None:
        """The saved members' trajectories of a call (those `output` names, or all)."""
        if self.spec.output is None:
            return None
        import jax

        from ..solver import slots

        saved = self.spec.output[3]
        keep = np.ones(len(ids), bool) if saved is None else np.isin(ids, saved)
        # Indexed on the host (a view of the CPU buffer): indexed on the device, each new
        # count would be a new XLA computation to compile. Where every member is kept the
        # view is the data (no copy: a worker's peak memory, `benchmarks/memory.py`).
        data = np.asarray(jax.device_get(finished.trajectories))
        if keep.all():
            data, where = data[:, :, : len(ids)], slice(None)
        else:
            (where,) = np.nonzero(keep)
            data = data[:, :, where]
        out = {"member": ids[where]}
        for name, rows in zip(slots.trajectory_rows(self.layout), data, strict=True):
            out[name] = rows.T  # (members, times)
        return _undefined_as_nan_trajectories(out, self.spec)


def preload() -> None:
    """What a worker imports to load a compiled solve, beyond this module's own imports:
    JAX (its backend starts later, at the first computation). A zygote imports it before
    it forks the workers (`processes.zygote_main`)."""
    import jax.experimental.serialize_executable  # noqa: F401

    from .. import compiled  # noqa: F401
    from ..solver import slots_compiled  # noqa: F401
