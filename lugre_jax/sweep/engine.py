"""The sweep engine: config → members → segments → solve (executor) → rows → store → table
and run facts, in bounded memory for a sweep of any size.

This process coordinates and imports no JAX: the members are generated, ordered and
handed out a block at a time, and each worker's rows are saved as they come back. What is
made of the table beyond its summary (the figure, global indices) is the caller's
`finish` (`studies/sweep_outputs.py`): the engine draws nothing.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
import threading
import time
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from ..errors import AdvisingError
from ..execution.executors import IN_FLIGHT, Executor, InProcess
from ..execution.progress import Progress
from ..execution.session import Rows, SessionSpec
from ..solver.status import Status
from . import extend as extend_mod
from . import queue as queue_mod
from . import sampling, trajectories, uncertainty
from .assemble import assemble, set_aside_damaged
from .config import RETRY_SEGMENT, RETRY_WIDTH, SweepConfig
from .preflight import plan
from .provenance import provenance
from .store import SweepStore


class SweepInterrupted(AdvisingError):
    """Ctrl-C during a sweep: what was done is saved; `resume=True` continues."""

    def __init__(self, store: SweepStore, done: int, total: int):
        self.store, self.done, self.total = store, done, total
        super().__init__(
            f"interrupted: {done} of {total} members saved in {store.root}; "
            "continue with {resume}"
        )


@dataclasses.dataclass
class SweepResult:
    table: Any  # pandas.DataFrame, or None when the results are a partitioned dataset
    run: dict[str, Any]
    store: SweepStore


class Finish(Protocol):
    """What a caller makes of a solved sweep before its run.json is written: called with
    the sweep's config (as run: extended, or as held) and its result, whose `run` it may
    add to (`seconds`, `notes`: saved in run.json). It may have a `preload()` method too,
    which imports what it needs (called in the background during the solve)."""

    def __call__(self, config: SweepConfig, result: SweepResult) -> None: ...


def session_spec(config: SweepConfig, *, retry: bool = False,
                 trajectories_saved: bool = True) -> SessionSpec:  # fmt: skip
    """What the workers need to solve `config`'s members (or its second pass);
    `trajectories_saved=False`: the members whose trajectories `[output]` does not save."""
    ex, sens = config.execution, config.sensitivity
    settings = config.simulation
    width, segment = ex.width, ex.segment
    if retry:
        settings = dataclasses.replace(settings, max_steps=ex.retry_max_steps)
        width, segment = RETRY_WIDTH, RETRY_SEGMENT
    output = None
    if config.output is not None and trajectories_saved:
        out = config.output
        wrt = 0 if sens is None else len(sens.wrt)
        saved = out.saved(sampling.count(config), config.path)  # None: all
        if saved is not None and not retry:
            width = trajectories.subset_width(len(saved), width)
        segment = min(segment, trajectories.segment_limit(out, wrt, width))
        output = (out.times, out.variables, out.sensitivities,
                  None if saved is None else tuple(int(m) for m in saved))  # fmt: skip
    return SessionSpec(
        settings=settings,
        base=tuple(sorted(config.base.items())),
        sensitivity=None if sens is None else (sens.metrics, sens.wrt),
        width=width,
        segment=segment,
        output=output,
    )


class _Stats:
    def __init__(self):
        self.rows = self.slot_steps = self.member_steps = 0
        self.seconds = []

    def add(self, rows: Rows) -> None:
        self.rows += len(rows)
        self.slot_steps += rows.slot_steps
        self.member_steps += rows.member_steps
        self.seconds.append(rows.seconds)

    def lockstep(self) -> float | None:
        return self.slot_steps / self.member_steps if self.member_steps else None


def _save(store: SweepStore, pass_name: str, rows: Rows, times=None) -> None:
    columns = {"member": rows.columns["member"], **rows.values,
               **{k: v for k, v in rows.columns.items() if k != "member"}}  # fmt: skip
    before = None
    if rows.trajectories is not None and len(rows.trajectories["member"]):
        data = {k: v for k, v in rows.trajectories.items() if k != "member"}
        # The part's trajectories first: a part on disk always has its trajectories.
        before = lambda part: trajectories.write(  # noqa: E731
            store.root / trajectories.DIRECTORY / part.name,
            rows.trajectories["member"], times, data)
    store.write_part(pass_name, columns, before=before)  # WriteFailed where the disk refuses


def _preload(finish) -> None:
    """Import, in the background, what the sweep needs once solved (pyarrow for its parts,
    pandas for its table, and what `finish` needs, matplotlib for a figure: ~0.7 s of CPU),
    while the workers start (a core is idle while JAX is imported) or solve: else it all
    comes after them."""

    def run() -> None:
        import pandas  # noqa: F401
        import pyarrow.parquet  # noqa: F401
        import scipy.special  # noqa: F401 - the summary's intervals

        if (preload := getattr(finish, "preload", None)) is not None:
            preload()

    threading.Thread(target=run, name="lugre-jax-preload", daemon=True).start()


def _solve_pass(executor, spec, segments, store, pass_name, bar, stats) -> None:
    times = None if spec.output is None else np.asarray(spec.output[0])
    for rows in executor.run(spec, segments):
        stats.add(rows)
        if len(rows):
            _save(store, pass_name, rows, times)
            bar.update(len(rows))


def solve_members(executor: Executor, spec: SessionSpec,
                  values: dict[str, np.ndarray]) -> Rows:  # fmt: skip
    """The members `values` (their ids, `member`, and each varied parameter) solved by
    `executor` under `spec` in one pass (no second pass for members out of steps), cut into
    segments as a sweep's are: their rows, in the order of their ids. For a caller that
    solves the same members again and again (a design study), the executor kept open."""
    segments = queue_mod.segments([values], spec.base_values(), spec.segment, order="cost",
                                  total=len(values["member"]),
                                  **_segment_sizes(executor, spec))  # fmt: skip
    rows = Rows.concatenate(list(executor.run(spec, segments)))
    order = np.argsort(rows.columns["member"], kind="stable")
    return Rows({k: v[order] for k, v in rows.columns.items()}, rows.seconds, rows.slot_steps,
                rows.member_steps, {k: v[order] for k, v in rows.values.items()})  # fmt: skip


def _stuck(store: SweepStore, config: SweepConfig, members: int) -> np.ndarray:
    """The members whose first-pass row says `max_steps` and that have no second-pass row."""
    stuck = np.zeros(members, bool)
    if config.execution.retry_max_steps <= config.simulation.max_steps:
        return stuck
    for table in store.read_parts("main", columns=["member", "status"]):
        status = table["status"].to_numpy()
        stuck[table["member"].to_numpy()[status == int(Status.MAX_STEPS)]] = True
    return stuck & ~store.done(members, "retry")


def make_executor(workers: int, cache_dir: str | None = None, scheduler: str | None = None,
                  spec: SessionSpec | None = None, local=None, warm: bool = False):  # fmt: skip
    """In this process (0 workers), local worker processes, or a Dask cluster
    (`tcp://HOST:PORT`, `local:N`) when `scheduler` is given. Workers given `spec` load
    its solve at once. `local`: the workers of `local:N` if started already
    (`dask_local.start_local`). `warm`: the local workers this process keeps between
    sweeps (`execution.warm`), started if there are none; closing the executor leaves
    them running."""
    if scheduler is not None:
        from ..execution.dask_local import start_local

        # local:N's workers start first: their zygote imports distributed and JAX meanwhile.
        local = local if local is not None else start_local(scheduler)
        try:
            from ..execution.dask_executor import DaskExecutor  # distributed: ~1 s to import
        except BaseException:
            if local is not None:
                local.close()
            raise
        return DaskExecutor(scheduler, cache_dir=cache_dir, workers=local, spec=spec)
    if workers == 0:
        return InProcess()
    if warm:
        from ..execution import warm as warm_pool

        return warm_pool.pool(workers, cache_dir, spec=spec)
    from ..execution.workers import WorkerPool

    return WorkerPool(workers, cache_dir, spec=spec)


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    replace: bool = False,
    executor: Executor | None = None,
    progress: bool = True,
    extend: int = 0,
    finish: Finish | None = None,
    warm: bool = False,
) -> SweepResult:
    """Run every member of `config` into `out_dir` (see `store.py` for the layout): the
    table, its summary and run.json; `finish` (e.g. `studies.sweep_outputs.SweepOutputs`:
    the figure, global indices) is called before run.json is written. A `finish` with a
    `preload()` method has it called in the background while the members are solved.

    `resume`: continue the sweep of this config that `out_dir` holds; `replace`: remove
    the sweep `out_dir` holds (with `resume`: only one of another config) and start over;
    `extend`: add this many members to the finished sweep of `config` that `out_dir`
    holds (`extend.py`), solving only those. A resume of an extended sweep continues it.
    `warm` (without `executor`): solve on the worker pool this process keeps between
    sweeps, and leave it running (`make_executor`; the Python API's `lugre_jax.run_sweep`).

    Raises what `preflight.plan` raises, and `StoreError` (DIR in use), before writing anything;
    `SweepInterrupted` on Ctrl-C and `store.WriteFailed` on a failed write, both after saving
    the finished members.
    """
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    checked = plan(config, out_dir, resume=resume, replace=replace, extend=extend,
                   check_members=False)  # below, while the workers start
    config, store, members, sizing = checked.config, checked.store, checked.members, checked.sizing
    before, resume = checked.before, checked.resume
    sha = config.sha256()
    own_executor = executor is None
    spec = session_spec(config)  # refuses [output] members the sweep does not have
    # Started now: the workers import JAX and load the compiled solve while this process
    # generates and checks the members.
    if own_executor:
        executor = make_executor(config.execution.workers, spec=spec, warm=warm)
    try:
        checked.check_members()
        store.lock()
        if checked.discard:
            store.discard()
        if before is not None:
            extend_mod.record(store, before, config)
    except BaseException:
        if own_executor:
            executor.terminate()
        raise
    try:
        store.create({"config_sha256": sha, "members": members, "config": config.resolved()})
        for line in set_aside_damaged(store, config, members):  # solved again below
            print(f"lugre-jax: warning: {line}", file=sys.stderr)
        trajectories.drop_orphans(store.root)  # their members are not done: solved again
        done = store.done(members)
        already = int(done.sum())
        base = config.base_values()
        stats = _Stats()
        bar = Progress(members, already, progress)
        _preload(finish)
        solve_started = time.perf_counter()
        setup_seconds = solve_started - t0
        retried = 0
        try:
            for part_spec, skip in _main_passes(config, spec, done):
                segments = queue_mod.segments(sampling.blocks(config), base, part_spec.segment,
                                              order=config.execution.order, skip=skip,
                                              total=int((~skip).sum()),
                                              **_segment_sizes(executor, part_spec))  # fmt: skip
                _solve_pass(executor, part_spec, segments, store, "main", bar, stats)
            # The wait for workers that were still starting is start-up, not solve.
            dealt = getattr(executor, "first_dealt", None)
            if dealt is not None and dealt > solve_started:
                setup_seconds += dealt - solve_started
                solve_started = dealt
            # Second pass: members that ran out of steps, with a larger budget, in a narrow
            # loop, so that a stuck member never holds the wide one up for long.
            stuck = _stuck(store, config, members)
            retried = int(stuck.sum())
            if retried:
                retry_spec = session_spec(config, retry=True)
                segments = queue_mod.segments(sampling.blocks(config), base,
                                              retry_spec.segment, order="none",
                                              skip=~stuck)  # fmt: skip
                _solve_pass(executor, retry_spec, segments, store, "retry", Progress(
                    0, 0, False), stats)  # fmt: skip
        except KeyboardInterrupt:
            executor.terminate()
            raise SweepInterrupted(store, int(store.done(members).sum()), members) from None
        except BaseException:
            executor.terminate()  # a lost worker pool or scheduler: what finished is saved
            raise
        finally:
            bar.close()
            if own_executor:
                executor.close()
        solve_seconds = time.perf_counter() - solve_started

        assemble_started = time.perf_counter()
        table, counts, where = assemble(store, config, members, sizing)
        assemble_seconds = time.perf_counter() - assemble_started
        solved = members - already
        run = {
            "config_path": config.path,
            "config_sha256": sha,
            "config": config.resolved(),
            "members": members,
            "results": str(where),
            "retried_members": retried,
            "resumed": resume,
            "extended_by": extend,
            "solved_this_run": int(solved),
            "started": started.isoformat(),
            "members_per_second": solved / solve_seconds if solve_seconds and solved else None,
            "lockstep": stats.lockstep(),
            "slot_steps": stats.slot_steps,
            "member_steps": stats.member_steps,
            "segment_seconds_median": float(np.median(stats.seconds)) if stats.seconds else None,
            "worker_seconds": float(sum(stats.seconds)),
            "status_counts": counts,
            "executor": executor.describe(),
            **provenance(),
        }
        # A table too large for memory is a partitioned dataset, and table is None.
        notes = run["notes"] = []
        summary_started = time.perf_counter()
        if table is not None:
            run.update(uncertainty.summarize(table, config, extend_mod.stages(store)))
        elif config.spec:
            notes.append("no summary and no spec probabilities were computed: the table is "
                         "a partitioned dataset")  # fmt: skip
        run["seconds"] = {"setup": setup_seconds, "solve": solve_seconds,
                          "assemble": assemble_seconds,
                          "summary": time.perf_counter() - summary_started}  # fmt: skip
        result = SweepResult(table, run, store)
        if finish is not None:
            finish(config, result)
        run["seconds"]["total"] = time.perf_counter() - t0
        run["wall_seconds"] = run["seconds"]["total"]
        run["solve_seconds"] = solve_seconds
        run["finished"] = dt.datetime.now(dt.UTC).isoformat()
        store.write_run(run)
        return result
    finally:
        store.release()


def _main_passes(config: SweepConfig, spec: SessionSpec, done: np.ndarray):
    """(spec, skip) of each part of the first pass. Where `[output]` saves a subset, its
    members run in a loop that saves them and the others in the plain loop: saving costs
    every slot of a loop its work (a grid evaluation per iteration), saved or not."""
    saved = None if spec.output is None else spec.output[3]
    if saved is None:
        return [(spec, done)]
    mask = np.zeros(len(done), bool)
    mask[np.asarray(saved, np.int64)] = True
    return [(spec, done | ~mask),
            (session_spec(config, trajectories_saved=False), done | mask)]


def _segment_sizes(executor, spec: SessionSpec) -> dict[str, int]:
    """How `queue.segments` cuts the queue for `executor`. The worker pool's slots carry
    members from one segment to the next: guided sizes (`holders`, the segments it holds
    at once: its processes, `IN_FLIGHT` each). A Dask task runs its segment to its end,
    its slots drained: equal segments in rounds of its threads (`parts`)."""
    described = executor.describe()  # once: a Dask cluster's asks every worker
    processes = int(described.get("threads") or described.get("workers") or 1)
    if described.get("kind") == "dask":
        return {"parts": processes}
    return {"holders": IN_FLIGHT * processes}
