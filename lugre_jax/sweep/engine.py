"""The sweep engine: config → members → chunks → solve (executor) → rows → store → plots."""

from __future__ import annotations

import dataclasses
import datetime as dt
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..solver import metrics as metrics_mod
from ..solver.sensitivity import derivative_name, elasticity_name
from ..solver.status import Status, labels
from . import chunks as chunks_mod
from . import sampling
from .config import SweepConfig
from .executors import Executor, make_executor
from .provenance import provenance
from .store import SweepStore, atomic_write_json
from .task import ChunkResult, ChunkTask, solve_chunk, worth_solving_here

RETRY_CHUNK_SIZE = 16  # members that exhausted the first budget: few, and slow


class SweepInterrupted(Exception):
    """Ctrl-C during a sweep: what was done is saved; `--resume` continues."""

    def __init__(self, store: SweepStore, done: int, total: int):
        self.store, self.done, self.total = store, done, total
        super().__init__(
            f"interrupted: {done} of {total} chunks saved in {store.root}; continue with --resume"
        )


@dataclasses.dataclass
class SweepResult:
    table: pd.DataFrame
    run: dict[str, Any]
    store: SweepStore


def _rows(result: ChunkResult, values: dict[str, np.ndarray], pass_name: str) -> pd.DataFrame:
    columns = dict(result.columns)
    rows = pd.DataFrame({"member": columns.pop("member")})
    for name, v in values.items():
        rows[name] = v
    for name, v in columns.items():
        rows[name] = labels(v) if name == "status" else v
    rows["pass"] = pass_name
    return rows


class _Progress:
    def __init__(self, total: int, initial: int, enabled: bool):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=initial, unit="member", desc="sweep",
                            dynamic_ncols=True, smoothing=0.1)  # fmt: skip

    def update(self, n: int) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _run_tasks(executor: Executor, tasks, store: SweepStore, values, pass_name, progress, total):
    """Solve tasks, saving each chunk as soon as it returns; Ctrl-C stops cleanly."""
    seconds = []
    try:
        results = executor.map_unordered(solve_chunk, tasks, local=worth_solving_here)
        for result in results:
            store.write_chunk(result.name, _rows(result, values[result.name], pass_name))
            seconds.append(result.seconds)
            progress.update(len(result.columns["member"]))
    except KeyboardInterrupt:
        executor.terminate()
        progress.close()
        raise SweepInterrupted(store, len(store.done()), total) from None
    except BaseException:
        # A lost scheduler or chunk: what finished is saved; stop the rest now.
        executor.terminate()
        raise
    return seconds


def run_sweep(
    config: SweepConfig,
    out_dir: str | Path,
    *,
    resume: bool = False,
    executor: Executor | None = None,
    progress: bool = True,
    plots: bool = True,
) -> SweepResult:
    """Run every member of `config` into `out_dir` (see `store.py` for the layout).

    Raises `ConfigError` (bad members) and `StoreError` (DIR in use) before writing
    anything; `SweepInterrupted` on Ctrl-C after saving the finished chunks.
    """
    started = dt.datetime.now(dt.UTC)
    t0 = time.perf_counter()
    members = sampling.members(config)
    sha = config.sha256()
    store = SweepStore(out_dir)
    store.check(sha, len(members), resume=resume)

    base = config.base_params()
    execution = config.execution
    main_chunks = chunks_mod.plan(members, base, execution.chunk_size, order=execution.order)
    store.create({"config_sha256": sha, "members": len(members), "chunks": len(main_chunks),
                  "config": config.resolved()})  # fmt: skip
    done = store.done()
    own_executor = executor is None
    executor = make_executor(execution.workers) if own_executor else executor

    sens = config.sensitivity
    sens_spec = None if sens is None else (sens.metrics, sens.wrt)

    def tasks_for(chunk_list, settings, size):
        return [
            ChunkTask(c.name, c.members, c.values, dict(config.base), settings, size, sens_spec)
            for c in chunk_list
            if c.name not in done
        ]

    values = {c.name: c.values for c in main_chunks}
    size = chunk_shape(len(members), execution.chunk_size)
    # Most expensive chunks first (the plan is ordered by predicted cost), so the workers
    # finish together instead of one running the slowest chunk alone at the end.
    todo = tasks_for(main_chunks[::-1], config.simulation, size)
    already = sum(len(c.members) for c in main_chunks if c.name in done)
    bar = _Progress(len(members), already, progress)
    solve_started = time.perf_counter()
    try:
        seconds = _run_tasks(executor, todo, store, values, "main", bar, len(main_chunks))
        first = store.read_chunks("chunk")

        # Second pass: members that ran out of steps get a larger budget in small chunks,
        # so a stuck member never holds up a full chunk for long.
        retry_table = _retry_members(first, members, config)
        retried = 0
        if len(retry_table):
            settings = dataclasses.replace(config.simulation, max_steps=execution.retry_max_steps)
            retry_chunks = chunks_mod.plan(retry_table, base, RETRY_CHUNK_SIZE, order="none",
                                           prefix="retry")  # fmt: skip
            values.update({c.name: c.values for c in retry_chunks})
            retried = len(retry_table)
            retry_tasks = tasks_for(retry_chunks, settings, RETRY_CHUNK_SIZE)
            total = len(main_chunks) + len(retry_chunks)
            seconds += _run_tasks(executor, retry_tasks, store, values, "retry", bar, total)
    finally:
        bar.close()
        if own_executor:
            executor.close()
    solve_seconds = time.perf_counter() - solve_started

    table = _assemble(store, members, config)
    store.write_results(table)
    counts = table["status"].value_counts().to_dict()
    wall = time.perf_counter() - t0
    run = {
        "config_path": config.path,
        "config_sha256": sha,
        "config": config.resolved(),
        "members": len(members),
        "chunks": len(main_chunks),
        "retried_members": retried,
        "resumed": resume,
        "solved_this_run": int(len(members) - already),
        "started": started.isoformat(),
        "finished": dt.datetime.now(dt.UTC).isoformat(),
        "wall_seconds": wall,
        "solve_seconds": solve_seconds,
        "members_per_second": (len(members) - already) / solve_seconds if solve_seconds else None,
        "chunk_seconds_median": float(np.median(seconds)) if seconds else None,
        # Time inside the solves (first chunk per worker includes loading the compiled
        # function): members / (this / workers) is the engine's throughput without start-up.
        "chunk_seconds_sum": float(np.sum(seconds)) if seconds else None,
        "status_counts": {str(k): int(v) for k, v in counts.items()},
        "executor": executor.describe(),
        **provenance(),
    }
    if sens is not None and sens.global_method:
        from ..studies.global_sensitivity import analyse

        atomic_write_json(store.root / "global_sensitivity.json", analyse(table, config))
    store.write_run(run)
    if plots:
        from .. import plots as plots_mod

        plots_mod.sweep_figures(table, sampling.varied_names(members), store.plots_dir,
                                log_names=_log_names(config))  # fmt: skip
    return SweepResult(table, run, store)


def chunk_shape(members: int, chunk_size: int) -> int:
    """The padded batch size: `chunk_size`, or the next power of two for a small sweep."""
    return min(chunk_size, 1 << max(members - 1, 0).bit_length())


def _retry_members(first: pd.DataFrame, members: pd.DataFrame, config: SweepConfig):
    if config.execution.retry_max_steps <= config.simulation.max_steps:
        return members.iloc[:0]
    stuck = first.loc[first["status"] == Status.MAX_STEPS.label, "member"]
    return members[members["member"].isin(stuck)].reset_index(drop=True)


def _assemble(store: SweepStore, members: pd.DataFrame, config: SweepConfig) -> pd.DataFrame:
    """One row per member, in member order; a retried member's second-pass row wins."""
    table = pd.concat([store.read_chunks("chunk"), store.read_chunks("retry")], ignore_index=True)
    table = table.drop_duplicates("member", keep="last").sort_values("member")
    table = table.reset_index(drop=True)
    if len(table) != len(members) or not np.array_equal(table["member"], members["member"]):
        raise RuntimeError(f"{store.root}: chunk files do not cover every member exactly once")
    order = (["member"] + sampling.varied_names(members)
             + list(metrics_mod.metric_names(config.simulation))
             + ["status", "num_steps", "pass"])  # fmt: skip
    sens = config.sensitivity
    if sens is not None:
        order += [derivative_name(m, p) for m in sens.metrics for p in sens.wrt]
        order += [elasticity_name(m, p) for m in sens.metrics for p in sens.wrt]
    return table[order]


def _log_names(config: SweepConfig) -> tuple[str, ...]:
    return tuple(spec.name for spec in config.params if spec.scale == "log")
