"""The sweep engine: config → members → segments → solve (executor) → rows → store → table
→ plots, in bounded memory for a sweep of any size.

This process coordinates and imports no JAX: the members are generated, ordered and
handed out a block at a time, and each worker's rows are saved as they come back.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..solver.status import Status
from . import extend as extend_mod
from . import queue as queue_mod
from . import sampling, uncertainty
from .assemble import assemble, set_aside_damaged
from .config import RETRY_SEGMENT, RETRY_WIDTH, SweepConfig
from .executors import IN_FLIGHT, Executor, InProcess
from .progress import Progress
from .provenance import provenance
from .session import Rows, SessionSpec
from .size import check_size
from .store import SweepStore, atomic_write_json, writing


class SweepInterrupted(Exception):
    """Ctrl-C during a sweep: what was done is saved; `--resume` continues."""

    def __init__(self, store: SweepStore, done: int, total: int):
        self.store, self.done, self.total = store, done, total
        super().__init__(
            f"interrupted: {done} of {total} members saved in {store.root}; "
            "continue with --resume"
        )


@dataclasses.dataclass
class SweepResult:
    table: Any  # pandas.DataFrame, or None when the results are a partitioned dataset
    run: dict[str, Any]
    store: SweepStore


def session_spec(config: SweepConfig, *, retry: bool = False) -> SessionSpec:
    """What the workers need to solve `config`'s members (or its second pass)."""
    ex, sens = config.execution, config.sensitivity
    settings = config.simulation
    width, segment = (ex.width, ex.segment) if ex.batching == "slots" else (ex.chunk_size,
                                                                         ex.segment)  # fmt: skip
    if retry:
        settings = dataclasses.replace(settings, max_steps=ex.retry_max_steps)
        width, segment = RETRY_WIDTH, RETRY_SEGMENT
    return SessionSpec(
        settings=settings,
        base=tuple(sorted(config.base.items())),
        sensitivity=None if sens is None else (sens.metrics, sens.wrt),
        batching=ex.batching,
        width=width,
        segment=segment,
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


def _save(store: SweepStore, pass_name: str, rows: Rows) -> None:
    columns = {"member": rows.columns["member"], **rows.values,
               **{k: v for k, v in rows.columns.items() if k != "member"}}  # fmt: skip
    store.write_part(pass_name, columns)  # WriteFailed where the disk refuses it


def _preload(plots: bool) -> None:
    """Import, in the background, what the sweep needs once solved (pyarrow for its parts,
    pandas for its table, matplotlib for its figure: ~0.7 s of CPU), while the workers
    start (a core is idle while JAX is imported) or solve: else it all comes after them."""

    def run() -> None:
        import pandas  # noqa: F401
        import pyarrow.parquet  # noqa: F401
        import scipy.special  # noqa: F401 - the summary's intervals

        if plots:
            from .. import plots as plots_mod  # noqa: F401

    threading.Thread(target=run, name="lugre-jax-preload", daemon=True).start()


def _solve_pass(executor, spec, segments, store, pass_name, bar, stats) -> None:
    for rows in executor.run(spec, segments):
        stats.add(rows)
        if len(rows):
            _save(store, pass_name, rows)
            bar.update(len(rows))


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
                  spec: SessionSpec | None = None, local=None):  # fmt: skip
    """In this process (0 workers), local worker processes, or a Dask cluster
    (`tcp://HOST:PORT`, `local:N`) when `scheduler` is given. Workers given `spec` load
    its solve at once. `local`: the workers of `local:N` if started already
    (`dask_local.start_local`)."""
    if scheduler is not None:
        from .dask_local import start_local

        # local:N's workers start first: their zygote imports distributed and JAX meanwhile.
        local = local if local is not None else start_local(scheduler)
        try:
            from .dask_executor import DaskExecutor  # distributed: ~1 s to import
        except BaseException:
            if local is not None:
                local.close()
            raise
        return DaskExecutor(scheduler, cache_dir=cache_dir, workers=local, spec=spec)
    if workers == 0:
        return InProcess()
    from .workers import WorkerPool

    return WorkerPool(workers, cache_dir, spec=spec)


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    replace: bool = False,
    executor: Executor | None = None,
    progress: bool = True,
    plots: bool = True,
    extend: int = 0,
) -> SweepResult:
    """Run every member of `config` into `out_dir` (see `store.py` for the layout).

    `resume`: continue the sweep of this config that `out_dir` holds; `replace`: remove
    the sweep `out_dir` holds (with `resume`: only one of another config) and start over;
    `extend`: add this many members to the finished sweep of `config` that `out_dir`
    holds (`extend.py`), solving only those. A resume of an extended sweep continues it.

    Raises `ConfigError` (bad or non-physical members), `SizeError` (too large for this
    machine) and `StoreError` (DIR unusable or in use) before writing anything;
    `SweepInterrupted` on Ctrl-C and `store.WriteFailed` on a failed write, both after saving
    the finished members.
    """
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    store = SweepStore(out_dir)
    before = None  # with `extend`: the config of the finished sweep DIR holds
    if extend:
        before = extend_mod.held(config, store)
        config = extend_mod.grown(config, store, extend)
        resume = True
    elif resume:
        config = extend_mod.held(config, store)
    members = sampling.count(config)
    sizing = check_size(config, members, out_dir)
    sha = config.sha256()
    if before is None:
        discard = store.check(sha, members, resume=resume, replace=replace)
    else:
        discard = store.check(before.sha256(), sampling.count(before), resume=True)
    own_executor = executor is None
    spec = session_spec(config)
    # Started now: the workers import JAX and load the compiled solve while this process
    # generates and checks the members.
    if own_executor:
        executor = make_executor(config.execution.workers, spec=spec)
    try:
        sampling.check(config)
        store.lock()
        if discard:
            store.discard()
            resume = False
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
        done = store.done(members)
        already = int(done.sum())
        base = config.base_values()
        stats = _Stats()
        bar = Progress(members, already, progress)
        _preload(plots)
        solve_started = time.perf_counter()
        setup_seconds = solve_started - t0
        retried = 0
        try:
            blocks = sampling.blocks(config)
            segments = queue_mod.segments(blocks, base, spec.segment,
                                          order=config.execution.order, skip=done,
                                          total=members - already,
                                          **_segment_sizes(executor, spec))  # fmt: skip
            _solve_pass(executor, spec, segments, store, "main", bar, stats)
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
        sens = config.sensitivity
        # A table too large for memory is a partitioned dataset, and table is None.
        notes = run["notes"] = []
        if table is None and (plots or (sens is not None and sens.global_method)):
            notes.append(f"the table is a partitioned dataset ({where}), too large to load "
                         "here at once: no plots and no global indices were made")  # fmt: skip
        if sens is not None and sens.global_method and table is not None:
            from ..studies.global_sensitivity import analyse

            atomic_write_json(store.global_path, analyse(table, config))
        plot_seconds = 0.0
        if plots and table is not None:
            plot_started = time.perf_counter()
            from .. import plots as plots_mod

            figure = store.plots_dir / "sweep.png"
            with writing(figure):  # matplotlib writes it: a full disk is an OSError there
                plots_mod.sweep_figure(table, sampling.varied_names(config), figure,
                                       log_names=_log_names(config),
                                       sensitivity=config.sensitivity)  # fmt: skip
            plot_seconds = time.perf_counter() - plot_started
        summary_started = time.perf_counter()
        if table is not None:
            run.update(uncertainty.summarize(table, config, extend_mod.stages(store)))
        elif config.spec:
            notes.append("no summary and no spec probabilities were computed: the table is "
                         "a partitioned dataset")  # fmt: skip
        summary_seconds = time.perf_counter() - summary_started
        run["seconds"] = {
            "setup": setup_seconds, "solve": solve_seconds, "assemble": assemble_seconds,
            "plots": plot_seconds, "summary": summary_seconds, "total": time.perf_counter() - t0,
        }  # fmt: skip
        run["wall_seconds"] = run["seconds"]["total"]
        run["solve_seconds"] = solve_seconds
        run["finished"] = dt.datetime.now(dt.UTC).isoformat()
        store.write_run(run)
        return SweepResult(table, run, store)
    finally:
        store.release()


def _segment_sizes(executor, spec: SessionSpec) -> dict[str, int]:
    """How `queue.segments` cuts the queue for `executor`. The worker pool's slots carry
    members from one segment to the next: guided sizes (`holders`, the segments it holds
    at once: its processes, `IN_FLIGHT` each). A Dask task runs its segment to its end,
    its slots drained: equal segments in rounds of its threads (`parts`)."""
    described = executor.describe()  # once: a Dask cluster's asks every worker
    processes = int(described.get("threads") or described.get("workers") or 1)
    if described.get("kind") == "dask" and spec.batching == "slots":
        return {"parts": processes}
    return {"holders": IN_FLIGHT * processes}


def _log_names(config: SweepConfig) -> tuple[str, ...]:
    return tuple(spec.name for spec in config.params
                 if spec.scale == "log" or spec.dist == "lognormal")  # fmt: skip
