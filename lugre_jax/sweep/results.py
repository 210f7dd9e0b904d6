"""What a finished sweep wrote, opened: its table as a DataFrame with its config and
run.json attached (`load`), and the table as a CSV whose header names each column's unit
(`export_csv`).

The table's values are SI, as the parquet holds them (pressures in Pa); the units come
from `model.names.unit`, the one table of units.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from ..model.names import unit
from .store import SweepStore


class NotASweep(FileNotFoundError):
    """DIR holds no finished sweep (no run.json or no table)."""


def _paths(sweep_dir: str | Path) -> tuple[Path, Path]:
    root = Path(sweep_dir)
    run_path = root / "run.json"
    if not run_path.is_file():
        raise NotASweep(f"{run_path} not found: is {root} a finished sweep?")
    run = json.loads(run_path.read_text())
    results = root / Path(run["results"]).name  # results.parquet or results/
    if not results.exists():
        raise NotASweep(f"{results} not found: is {root} a finished sweep?")
    return run_path, results


def load(sweep_dir: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The results table of the finished sweep in `sweep_dir`, one row per member in
    member order, SI units (`units` below).

    **Returns:** a DataFrame whose `attrs` hold `"config"` (the resolved config),
    `"run"` (run.json) and `"units"` ({column: unit}).

    **Raises:** `NotASweep` (a `FileNotFoundError`) where DIR holds no finished sweep;
    `ValueError` where its table is damaged (named, with how to rebuild it).
    """
    run_path, results = _paths(sweep_dir)
    if damaged := SweepStore(sweep_dir).unreadable_table():
        path, reason = damaged
        raise ValueError(f"{path}: {reason}; `lugre-jax sweep CONFIG --out {sweep_dir} "
                         "--resume` assembles the table again from its parts")  # fmt: skip
    table = pd.read_parquet(results, columns=columns)
    if "member" in table and not table["member"].is_monotonic_increasing:
        table = table.sort_values("member", kind="stable").reset_index(drop=True)
    run = json.loads(run_path.read_text())
    table.attrs.update(config=run["config"], run=run, units=units(table.columns))
    return table


def units(columns) -> dict[str, str]:
    """{column: its SI unit} ("-": a number without one, "": a label)."""
    return {c: unit(c) for c in columns}


def header(column: str) -> str:
    """'v_plateau [m/s]', 'status': a CSV header cell (SI units, as the values)."""
    u = unit(column)
    return f"{column} [{u}]" if u else column


def export_csv(sweep_dir: str | Path, path: str | Path) -> Path:
    """Write the whole table of the sweep in `sweep_dir` to the CSV `path`, each header
    cell `name [unit]` (SI; `status` and `pass` without one); return the path."""
    table = load(sweep_dir)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    table.rename(columns=header).to_csv(path, index=False, float_format="%.10g")
    return path
