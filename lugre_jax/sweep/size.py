"""Whether a sweep fits this machine, decided before anything is allocated or written.

The coordinator keeps one byte per member per pass (which members are done) and hands
members out a block at a time; workers hold a fixed number of slots. What grows with the
sweep is the results on disk, and the final table if it is assembled as one file in
memory: above `SINGLE_FILE_SHARE` of the available memory it is written as a partitioned
dataset instead (`store.py`).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

from ..errors import UsageError
from ..solver.columns import derivative_name, metric_names
from .config import RETRY_WIDTH, SweepConfig
from .sampling import WHOLE_DESIGN_LIMIT

WORKER_SHARE = 0.5  # of the available memory, for what the local workers hold together
TRACKING_SHARE = 0.25  # of the available memory, for the coordinator's per-member bytes
SINGLE_FILE_SHARE = 0.125  # of the available memory, for one table (pandas sorts it)
SINGLE_FILE_OVERHEAD = 4  # bytes in memory per byte of table while it is assembled


class SizeError(UsageError):
    """The sweep cannot run on this machine as planned (exit code 2)."""


@dataclasses.dataclass(frozen=True)
class Sizing:
    members: int
    row_bytes: int
    single_file: bool


def available_memory() -> int:
    """Bytes of memory available to this process (Linux: MemAvailable), else total."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def _human(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if n < 1000 or unit == "PB":
            return f"{n:.3g} {unit}"
        n /= 1000
    return f"{n:.3g} PB"


def worker_bytes(config: SweepConfig) -> int:
    """An upper estimate of what one worker holds, whatever the sweep's size: the slots'
    step history (16 bytes per slot and step, where t_settle is wanted; 8 per tangent
    more where it is differentiated) and the trajectory samples (`n_save`)."""
    sim, run, sens = config.simulation, config.execution, config.sensitivity
    tangents = len(sens.wrt) if sens is not None else 0
    passes = ((run.width, sim.max_steps),
              (RETRY_WIDTH, run.retry_max_steps))  # the second pass runs on few slots
    return max(width * (16 * (steps + 1) + 64 * sim.n_save) * (1 + tangents)
               for width, steps in passes)  # fmt: skip


def check_size(config: SweepConfig, members: int, out_dir: str | os.PathLike) -> Sizing:
    """The plan for `members` members, or `SizeError` naming what does not fit and how
    to proceed."""
    varied = len(config.params) or 8
    columns = 1 + varied + len(metric_names(config.simulation)) + 3
    if config.sensitivity is not None:
        sens = config.sensitivity
        columns += 2 * len([derivative_name(m, p) for m in sens.metrics for p in sens.wrt])
    row_bytes = 8 * columns
    memory = available_memory()
    where = next((p for p in (Path(out_dir), *Path(out_dir).resolve().parents) if p.exists()),
                 Path("."))  # fmt: skip
    free = shutil.disk_usage(where).free
    disk = members * row_bytes
    what = f"{members:,} members"
    whole = config.method == "lhs" or (config.sensitivity is not None
                                       and config.sensitivity.global_method == "sobol")
    if whole and members > WHOLE_DESIGN_LIMIT:
        design = "a Latin hypercube" if config.method == "lhs" else "a Saltelli design"
        raise SizeError(
            f"{config.path}: {what}: {design} is generated all at once, at most "
            f"{WHOLE_DESIGN_LIMIT:,} members; use method = 'sobol' or 'random' (generated "
            "block by block), or split the sweep"
        )
    held = worker_bytes(config) * max(config.execution.workers, 1)
    if held > WORKER_SHARE * memory:
        raise SizeError(
            f"{config.path}: execution: each worker would hold about "
            f"{_human(worker_bytes(config))} ({_human(held)} for "
            f"{max(config.execution.workers, 1)}; {_human(memory)} available): lower "
            "simulation.max_steps, execution.retry_max_steps, simulation.n_save or the "
            "batch width (execution.width), or use fewer workers"
        )
    tracking = 2 * members
    if tracking > TRACKING_SHARE * memory or disk > free:
        raise SizeError(
            f"{config.path}: {what}: keeping track of them takes {_human(tracking)} of "
            f"memory ({_human(memory)} available) and their results about {_human(disk)} of "
            f"disk ({_human(free)} free in {where}); split the sweep into parts of at most "
            f"{int(min(TRACKING_SHARE * memory / 2, free / row_bytes)):,} members, or run "
            "it where there is more"
        )
    single = SINGLE_FILE_OVERHEAD * members * row_bytes <= SINGLE_FILE_SHARE * memory
    return Sizing(members, row_bytes, single)
