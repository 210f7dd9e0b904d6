"""What a finished sweep wrote, opened: its table as a DataFrame with its config and
run.json attached (`load`), the table as a CSV whose header names each column's unit
(`export_csv`), and its saved trajectories as a labelled array (`open_trajectories`).

The table's values are SI, as the parquet holds them (pressures in Pa); the units come
from `model.names.unit`, the one table of units. `open_trajectories` reads only the
files' footers on opening (each lists its members): the values are dask arrays, one chunk
per file, read when computed (`.load()`, `.compute()`, a plot), so 100,000 saved members
open in the time it takes to list them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from ..model.names import unit
from .store import SweepStore
from .trajectories import DIRECTORY, MEMBERS_KEY, TIMES_KEY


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


# A member's trajectory from a later pass (the second pass of members that ran out of
# steps) replaces its earlier one, as its row does in the table (`store.PASSES`).
_PASS_ORDER = ("main", "retry")


def open_trajectories(directory: str | Path):
    """The trajectories saved by the sweep in `directory` as an `xarray.Dataset`.

    Dims `member` × `t`; one data variable per saved variable (`v`, `p2`, ...) and per
    derivative (`d_v_d_m`, ...), NaN after a member's run ended; along `member`, the
    members' varied parameters and `status` (and `t_end`, where the run ended) as
    coordinates. Lazy (dask): nothing is read until computed.
    """
    import dask
    import dask.array as da
    import pyarrow.parquet as pq
    import xarray as xr

    root = Path(directory)
    files = sorted((root / DIRECTORY).glob("*.parquet"),
                   key=lambda p: (_PASS_ORDER.index(p.name.split("-")[0]), p.name))  # fmt: skip
    if not files:
        raise FileNotFoundError(f"{root}: no saved trajectories (a sweep saves them where "
                                "its config has an [output] table)")  # fmt: skip
    footers = [pq.read_schema(path) for path in files]
    names = [n for n in footers[0].names if n not in ("member", "t")]
    n_times = int(footers[0].metadata[TIMES_KEY])
    members = [np.asarray(json.loads(f.metadata[MEMBERS_KEY]), np.int64) for f in footers]
    times = _times(files[0], n_times)

    # The last file holding a member wins; members in id order.
    every = np.concatenate(members)
    position = np.arange(len(every))
    latest = {}
    for m, i in zip(every.tolist(), position.tolist(), strict=True):
        latest[m] = i
    ids = np.asarray(sorted(latest), np.int64)
    take = np.asarray([latest[m] for m in ids.tolist()], np.int64)

    def column(path: Path, name: str, count: int) -> np.ndarray:
        table = pq.read_table(path, columns=[name])
        return table[name].to_numpy().reshape(count, n_times)

    data = {}
    for name in names:
        chunks = [da.from_delayed(dask.delayed(column)(path, name, len(m)),
                                  shape=(len(m), n_times), dtype=np.float64)
                  for path, m in zip(files, members, strict=True)]  # fmt: skip
        data[name] = (("member", "t"), da.concatenate(chunks)[take])
    coords = {"member": ids, "t": times, **_member_coords(root, ids)}
    dataset = xr.Dataset(data, coords=coords)
    dataset["t"].attrs["units"] = "s"
    return dataset


def _times(path: Path, n_times: int) -> np.ndarray:
    """The grid: the `t` of the first member of a file (its first batch only)."""
    import pyarrow.parquet as pq

    batch = next(pq.ParquetFile(path).iter_batches(batch_size=n_times, columns=["t"]))
    return batch["t"].to_numpy()


def _member_coords(root: Path, ids: np.ndarray) -> dict:
    """status, t_end and the varied parameters of the members `ids`, from the table (or
    from its parts, for a sweep not assembled yet)."""
    import pyarrow.dataset as ds

    run = root / "run.json"
    manifest = root / "manifest.json"
    config = json.loads((run if run.exists() else manifest).read_text())["config"]
    varied = list(config.get("params", {}))
    if (root / "results.parquet").exists():
        source = ds.dataset(root / "results.parquet")
    elif (root / "results").is_dir():
        source = ds.dataset(root / "results")
    else:
        source = ds.dataset(sorted(map(str, (root / "parts").glob("*.parquet"))))
    wanted = [c for c in ["member", "status", "t_end", *varied] if c in source.schema.names]
    table = source.to_table(columns=wanted)
    member = table["member"].to_numpy()
    # The last row of a member wins (the parts of a second pass come after the first's).
    order = {m: i for i, m in enumerate(member.tolist())}
    rows = np.asarray([order.get(m, -1) for m in ids.tolist()])
    out = {}
    for name in wanted[1:]:
        values = table[name].to_numpy(zero_copy_only=False)
        out[name] = ("member", values[rows])
    return out
