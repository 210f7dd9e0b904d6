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

from ..errors import UsageError
from ..model.names import is_metric, long_name, unit
from ..paths import check_output_file
from ..solver.status import labels as status_labels
from .store import GLOBAL_SENSITIVITY, SweepStore, damaged, read_checked, read_json
from .trajectories import DIRECTORY, MEMBERS_KEY, TIMES_KEY, Output


class NotASweep(UsageError, FileNotFoundError):
    """DIR holds no finished sweep (no run.json or no table)."""


def finished(sweep_dir: str | Path) -> tuple[dict, Path]:
    """(run.json, the table's path) of the finished sweep in `sweep_dir`, each checked.

    **Raises:** `NotASweep` where DIR holds no finished sweep; `DamagedFile` (a
    `ValueError`) where run.json or the table cannot be read, named."""
    root = Path(sweep_dir)
    run_path = root / "run.json"
    try:
        run = read_json(run_path, root)
    except FileNotFoundError:
        raise NotASweep(f"{run_path} not found: is {root} a finished sweep?") from None
    if not _has_sweep_keys(run, results=True):
        raise damaged(run_path, "damaged, not a sweep's run.json (no results, config or "
                      "members)", root)  # fmt: skip
    results = root / Path(run["results"]).name  # results.parquet or results/
    if not results.exists():
        raise NotASweep(f"{results} not found: is {root} a finished sweep?")
    if problem := SweepStore(root).unreadable_table():
        raise damaged(*problem, root)
    return run, results


def _has_sweep_keys(data: dict, results: bool = False) -> bool:
    """Whether run.json (`results`) or the manifest holds what its readers take from it."""
    return (isinstance(data.get("config"), dict) and isinstance(data.get("members"), int)
            and (not results or isinstance(data.get("results"), str)))  # fmt: skip


def check(sweep_dir: str | Path) -> dict:
    """Check every file the finished sweep in `sweep_dir` holds that its report reads
    (run.json, the table, the global indices, the trajectories' footers) before any is
    used; return its run.json. Raises as `finished` does."""
    root = Path(sweep_dir)
    run, _ = finished(root)
    if (root / GLOBAL_SENSITIVITY).exists():
        read_json(root / GLOBAL_SENSITIVITY, root)
    if run["config"].get("output") is not None or (root / DIRECTORY).exists():
        _trajectory_files(root)
    return run


def _read_table(path: Path, root: Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The parquet table at `path`, or `DamagedFile`: a file whose footer reads may still
    hold a damaged page."""
    import pyarrow as pa

    try:
        return pd.read_parquet(path, columns=columns)
    except (OSError, pa.ArrowException) as exc:
        reason = f"damaged, not a readable parquet file ({str(exc).splitlines()[0]})"
        raise damaged(path, reason, root) from None


def load(sweep_dir: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The results table of the finished sweep in `sweep_dir`, one row per member in
    member order, SI units (`units` below).

    **Returns:** a DataFrame whose `attrs` hold `"config"` (the resolved config),
    `"run"` (run.json) and `"units"` ({column: unit}).

    **Raises:** `NotASweep` (a `FileNotFoundError`) where DIR holds no finished sweep;
    `DamagedFile` (a `ValueError`) where one of its files is damaged (named, with how to
    rebuild it). Both are `lugre_jax.errors.UsageError`s.
    """
    run, results = finished(sweep_dir)
    table = _read_table(results, Path(sweep_dir), columns)
    if "member" in table and not table["member"].is_monotonic_increasing:
        table = table.sort_values("member", kind="stable").reset_index(drop=True)
    return annotate(table, run)


def annotate(table: pd.DataFrame, run: dict) -> pd.DataFrame:
    """`table` with the `attrs` that `load` gives it: `"config"`, `"run"` (run.json's
    contents, `run`) and `"units"`."""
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
    cell `name [unit]` (SI; `status` and `pass` without one); return the path.

    **Raises:** `PathError` where `path` cannot be written, before anything is read; as
    `load` does."""
    path = check_output_file(path, "CSV")
    table = load(sweep_dir)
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
    members' varied parameters, metrics and `status` as coordinates
    (`ds.isel(member=int(ds.v_plateau.argmax()))`: the fastest member). Every variable
    and coordinate has `units` (SI, as the table: pressures in Pa; "-": none) and
    `long_name`. Lazy (dask): nothing is read until computed.

    **Raises:** `DamagedFile` (a `lugre_jax.errors.UsageError`) where a trajectory file
    cannot be read or one a saved member needs is missing, named; `FileNotFoundError`
    (also a `UsageError`) where the sweep saved none.
    """
    import dask
    import dask.array as da
    import pyarrow as pa
    import pyarrow.parquet as pq
    import xarray as xr

    root = Path(directory)
    files, footers = _trajectory_files(root)
    names = [n for n in footers[0].schema.names if n not in ("member", "t")]
    n_times = int(footers[0].metadata[TIMES_KEY])
    members = [np.asarray(json.loads(f.metadata[MEMBERS_KEY]), np.int64) for f in footers]
    times = _times(files[0], n_times, root)

    # The last file holding a member wins; members in id order.
    every = np.concatenate(members)
    position = np.arange(len(every))
    latest = {}
    for m, i in zip(every.tolist(), position.tolist(), strict=True):
        latest[m] = i
    ids = np.asarray(sorted(latest), np.int64)
    take = np.asarray([latest[m] for m in ids.tolist()], np.int64)

    def column(path: Path, name: str, count: int) -> np.ndarray:
        try:
            table = pq.read_table(path, columns=[name])
        except (OSError, pa.ArrowException) as exc:  # a page damaged under a sound footer
            raise damaged(path, f"damaged ({str(exc).splitlines()[0]})", root) from None
        return table[name].to_numpy().reshape(count, n_times)

    data = {}
    for name in names:
        chunks = [da.from_delayed(dask.delayed(column)(path, name, len(m)),
                                  shape=(len(m), n_times), dtype=np.float64)
                  for path, m in zip(files, members, strict=True)]  # fmt: skip
        data[name] = (("member", "t"), da.concatenate(chunks)[take])
    coords = {"member": ids, "t": times, **_member_coords(root, ids)}
    dataset = xr.Dataset(data, coords=coords)
    for name in [*dataset.data_vars, *dataset.coords]:
        dataset[name].attrs.update(units=unit(name) or "-", long_name=long_name(name))
    return dataset


class _NoTrajectories(UsageError, FileNotFoundError):
    """The sweep saved no trajectories."""


def _trajectory_files(root: Path) -> tuple[list[Path], list]:
    """The trajectory files of the sweep in `root`, in the order they win (a second
    pass's last), and their footers (`pyarrow.parquet.FileMetaData`), each checked; every
    saved member of the table (or of its parts) has its file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    directory = root / DIRECTORY
    if directory.exists() and not directory.is_dir():
        raise damaged(directory, "damaged: a file, not the trajectories' directory", root)
    files = sorted(directory.glob("*.parquet") if directory.is_dir() else [],
                   key=lambda p: (_pass_rank(p), p.name))  # fmt: skip
    if not files and not _saving(root):
        raise _NoTrajectories(f"{root}: no saved trajectories (a sweep saves them where its "
                              "config has an [output] table)")  # fmt: skip
    footers = []
    for path in files:
        try:
            footer = pq.read_metadata(path)
            listed = json.loads(footer.metadata[MEMBERS_KEY])
            times = int(footer.metadata[TIMES_KEY])
        except (OSError, pa.ArrowException) as exc:
            raise damaged(path, f"damaged, not a readable parquet file "
                          f"({str(exc).splitlines()[0]})", root) from None  # fmt: skip
        except (KeyError, TypeError, ValueError):
            raise damaged(path, "damaged, not a trajectory file of lugre_jax (no list of its "
                          "members)", root) from None  # fmt: skip
        if footer.num_rows != len(listed) * times:
            raise damaged(path, f"damaged: {footer.num_rows} rows, not {len(listed)} members "
                          f"× {times} times", root)  # fmt: skip
        if footers and footer.schema.names != footers[0].schema.names:
            raise damaged(path, f"not a trajectory file of this sweep (its columns are not "
                          f"those of {files[0].name})", root)  # fmt: skip
        footers.append(footer)
    _check_coverage(root, files, footers)
    return files, footers


def _pass_rank(path: Path) -> int:
    first = path.name.split("-")[0]
    return _PASS_ORDER.index(first) if first in _PASS_ORDER else len(_PASS_ORDER)


def _config(root: Path) -> tuple[dict, int]:
    """(the resolved config, its member count) of the sweep in `root`: its run.json's,
    or its manifest's for a sweep still running."""
    if (root / "run.json").exists():
        run, _ = finished(root)
        return run["config"], run["members"]
    if not (root / "manifest.json").exists():
        raise NotASweep(f"{root}: no run.json and no manifest.json: is it a sweep?")
    manifest = SweepStore(root).manifest()
    if not _has_sweep_keys(manifest):
        raise damaged(root / "manifest.json", "damaged, not a sweep's manifest (no config or "
                      "members)")  # fmt: skip
    return manifest["config"], manifest["members"]


def _saving(root: Path) -> bool:
    """Whether the sweep in `root` saves trajectories (its config has `[output]`)."""
    if not (root / "run.json").exists() and not (root / "manifest.json").exists():
        return False
    return _config(root)[0].get("output") is not None


def _check_coverage(root: Path, files: list[Path], footers: list) -> None:
    """`DamagedFile` naming the first trajectory file that is missing: a table part holds
    a saved member that no trajectory file lists (never a silently shorter Dataset)."""
    config, count = _config(root)
    if config.get("output") is None:
        return
    try:
        saved = Output.from_resolved(config["output"]).saved(count)
    except (KeyError, TypeError, ValueError):
        raise damaged(root / "run.json", "damaged: its [output] table is not one of lugre_jax",
                      root) from None  # fmt: skip
    listed = set()
    for footer in footers:
        listed.update(json.loads(footer.metadata[MEMBERS_KEY]))
    for part in SweepStore(root).part_files():
        table, reason = read_checked(part, columns=["member"])
        if reason is not None:
            raise damaged(part, reason, root)
        member = table["member"].to_numpy()
        want = member if saved is None else member[np.isin(member, saved)]
        if lost := sorted(set(want.tolist()) - listed):
            raise damaged(root / DIRECTORY / part.name, f"missing (the trajectories of "
                          f"member {lost[0]} and {len(lost) - 1} more)", root)  # fmt: skip


def _times(path: Path, n_times: int, root: Path) -> np.ndarray:
    """The grid: the `t` of the first member of a file (its first batch only)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        batch = next(pq.ParquetFile(path).iter_batches(batch_size=n_times, columns=["t"]))
    except (OSError, pa.ArrowException, StopIteration) as exc:
        raise damaged(path, f"damaged, no time grid ({type(exc).__name__})", root) from None
    return batch["t"].to_numpy()


def _member_coords(root: Path, ids: np.ndarray) -> dict:
    """status, the varied parameters and the metrics of the members `ids`, from the table
    (or from its parts, for a sweep not assembled yet)."""
    import pyarrow as pa
    import pyarrow.dataset as ds

    config, _ = _config(root)
    varied = list(config.get("params", {}))
    if (root / "run.json").exists():
        where = finished(root)[1]
        source = ds.dataset(where)
    else:
        where = root / "parts"
        source = ds.dataset(sorted(map(str, (root / "parts").glob("*.parquet"))))
    present = source.schema.names
    metrics = [c for c in present if is_metric(c)]
    wanted = [c for c in dict.fromkeys(["member", "status", *varied, *metrics])
              if c in present]  # fmt: skip
    try:
        table = source.to_table(columns=wanted)
    except (OSError, pa.ArrowException) as exc:
        raise damaged(where, f"damaged ({str(exc).splitlines()[0]})", root) from None
    member = table["member"].to_numpy()
    # The last row of a member wins (the parts of a second pass come after the first's).
    order = {m: i for i, m in enumerate(member.tolist())}
    if missing := [m for m in ids.tolist() if m not in order]:
        raise damaged(where, f"holds no row of member {missing[0]}, whose trajectory is "
                      "saved", root)  # fmt: skip
    rows = np.asarray([order[m] for m in ids.tolist()])
    out = {}
    for name in wanted[1:]:
        values = table[name].to_numpy(zero_copy_only=False)[rows]
        if name == "status" and np.issubdtype(values.dtype, np.integer):
            values = status_labels(values)  # the parts hold the codes, the table the labels
        out[name] = ("member", values)
    return out
