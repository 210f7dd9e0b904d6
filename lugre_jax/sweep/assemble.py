"""The saved parts of a sweep → its results table: one row per member, in member order.

A member's row from the second pass (`retry`) replaces its first-pass row. Status codes
become their labels, and elasticities (θ/y)·∂y/∂θ are added beside the derivatives.
Written as `results.parquet`, or, for a table too large for memory (`size.Sizing`), as
the partitioned dataset `results/`, part by part.
"""

from __future__ import annotations

import os
from collections import Counter

import numpy as np

from ..solver.columns import (
    DERIVED_METRICS,
    add_derived,
    derivative_name,
    derived_derivatives,
    elasticity_name,
    metric_names,
)
from ..solver.status import labels
from . import sampling, trajectories
from .config import SweepConfig
from .size import Sizing
from .store import SweepStore, read_checked, write_table, writing


def column_order(config: SweepConfig) -> list[str]:
    order = (["member"] + sampling.varied_names(config) + list(metric_names(config.simulation))
             + list(DERIVED_METRICS) + ["status", "num_steps", "pass"])  # fmt: skip
    sens = config.sensitivity
    if sens is not None:
        order += [derivative_name(m, p) for m in sens.metrics for p in sens.wrt]
        order += derived_derivatives(sens.metrics, sens.wrt)
        order += [elasticity_name(m, p) for m in _differentiated(sens) for p in sens.wrt]
    return order


def _differentiated(sens) -> list[str]:
    """The metrics with derivative columns: those asked for, and the derived ones."""
    derived = [m for m in DERIVED_METRICS if derived_derivatives(sens.metrics, sens.wrt)]
    return [*sens.metrics, *derived]


def part_columns(config: SweepConfig) -> list[str]:
    """The columns every part of `config`'s sweep holds (`engine._save`)."""
    made = {"pass", *DERIVED_METRICS}
    sens = config.sensitivity
    if sens is not None:
        made |= {elasticity_name(m, p) for m in _differentiated(sens) for p in sens.wrt}
        made |= set(derived_derivatives(sens.metrics, sens.wrt))
    return [name for name in column_order(config) if name not in made]


def set_aside_damaged(store: SweepStore, config: SweepConfig, members: int) -> list[str]:
    """Rename every saved part that cannot be read, lacks a column or names members that
    are not this sweep's (a crash of the machine, a user's edit) out of the parts, so that
    its members are solved again; return a line for each."""
    expected = set(part_columns(config))
    lines = []
    for path in (store.results_path, store.run_path, store.global_path):
        if path.is_dir():  # what the sweep writes again at its end cannot replace a directory
            moved = store.set_aside(path)
            lines.append(f"{path}: a directory, not a file; moved to {moved.name}, written "
                         "again")  # fmt: skip
    saved = _saved_mask(store, config, members)
    for path in store.part_files():
        table, reason = read_checked(path)  # every page: a part is small
        if reason is None and (missing := sorted(expected - set(table.column_names))):
            reason = f"not a part of this sweep (no column {missing[0]})"
        member = table["member"].to_numpy() if reason is None else None
        if reason is None and len(member) and (member.min() < 0 or member.max() >= members):
            reason = f"not a part of this sweep (members beyond 0..{members - 1})"
        if reason is None and saved is not None:
            lines += _set_aside_trajectories(store, config, path, member[saved[member]])
        elif reason is not None:
            moved = store.set_aside(path)
            lines.append(f"{path}: {reason}; moved to {moved.name}, its members are solved "
                         "again")  # fmt: skip
    return lines


def _saved_mask(store: SweepStore, config: SweepConfig, members: int) -> np.ndarray | None:
    """Which members have their trajectories saved (None: no `[output]`). A file where
    the trajectories' directory should be is set aside first: its parts are solved again."""
    if config.output is None:
        return None
    directory = store.trajectories_dir
    if directory.exists() and not directory.is_dir():
        store.set_aside(directory)
    ids = config.output.saved(members, config.path)
    mask = np.ones(members, bool) if ids is None else np.zeros(members, bool)
    if ids is not None:
        mask[ids] = True
    return mask


def _set_aside_trajectories(store: SweepStore, config: SweepConfig, part, saved) -> list[str]:
    """Set the part `part` aside, with its trajectory file, where that file is missing or
    is not the trajectories of the part's saved members `saved`: the part's members are
    solved again, rows and trajectories (each is saved once). Returns a line, or none."""
    if not len(saved):
        return []
    output, sens = config.output, config.sensitivity
    path = store.trajectories_dir / part.name
    names = output.names(sens.wrt if sens is not None else ())
    reason = trajectories.file_problem(path, saved, names, len(output.times))
    if reason is None:
        return []
    if os.path.lexists(path):
        store.set_aside(path)
    moved = store.set_aside(part)
    return [f"{path}: {reason}; its part moved to {moved.name}, its members are solved again"]


def _finish(columns: dict[str, np.ndarray], config: SweepConfig, pass_name: str) -> dict:
    """A part's columns as the results table has them."""
    sens = config.sensitivity
    out = add_derived(columns, sens.wrt if sens is not None else ())
    out["status"] = labels(out["status"])
    out["pass"] = np.full(len(out["member"]), pass_name)
    if sens is not None:
        base = config.base_values()
        for m in _differentiated(sens):
            for p in sens.wrt:
                theta = out[p] if p in out else np.full(len(out["member"]), base[p])
                with np.errstate(divide="ignore", invalid="ignore"):
                    out[elasticity_name(m, p)] = out[derivative_name(m, p)] * theta / out[m]
    return {name: out[name] for name in column_order(config)}


def _parts(store: SweepStore, config: SweepConfig, members: int):
    """(columns, pass) of every saved part, first-pass rows of retried members left out."""
    retried = store.done(members, "retry")
    for pass_name in ("main", "retry"):
        for table in store.read_parts(pass_name):
            columns = {name: table[name].to_numpy() for name in table.column_names}
            if pass_name == "main" and retried.any():
                keep = ~retried[columns["member"]]
                columns = {k: v[keep] for k, v in columns.items()}
            yield _finish(columns, config, pass_name)


def assemble(store: SweepStore, config: SweepConfig, members: int, sizing: Sizing):
    """Write the results; return (table or None, status counts, where they are)."""
    counts: Counter = Counter()
    seen = np.zeros(members, np.int64)
    if sizing.single_file:
        import pandas as pd

        frames = [pd.DataFrame(columns) for columns in _parts(store, config, members)]
        table = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame(
            {name: [] for name in column_order(config)})  # fmt: skip
        table = table.sort_values("member", kind="stable").reset_index(drop=True)
        np.add.at(seen, table["member"].to_numpy(), 1)
        _check_coverage(store, seen)
        counts.update(table["status"].value_counts().to_dict())
        write_table(store.results_path, {k: table[k].to_numpy() for k in table.columns})
        return table, {str(k): int(v) for k, v in counts.items()}, store.results_path
    with writing(store.dataset_dir):
        store.dataset_dir.mkdir(exist_ok=True)
    for i, columns in enumerate(_parts(store, config, members)):
        np.add.at(seen, columns["member"], 1)
        counts.update(Counter(columns["status"].tolist()))
        write_table(store.dataset_dir / f"part-{i:06d}.parquet", columns)
    _check_coverage(store, seen)
    return None, {str(k): int(v) for k, v in counts.items()}, store.dataset_dir


def _check_coverage(store: SweepStore, seen: np.ndarray) -> None:
    if not np.all(seen == 1):
        missing, twice = int((seen == 0).sum()), int((seen > 1).sum())
        raise RuntimeError(f"{store.root}: the saved parts miss {missing} members and hold "
                           f"{twice} twice; the sweep is incomplete")  # fmt: skip

