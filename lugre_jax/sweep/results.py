"""Reading a sweep's outputs back: `open_trajectories(DIR)`, the saved trajectories as a
labelled array (xarray), lazily.

Only the files' footers are read on opening (each lists its members): the values are
dask arrays, one chunk per file, read when computed (`.load()`, `.compute()`, a plot).
So 100,000 saved members open in the time it takes to list them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .trajectories import DIRECTORY, MEMBERS_KEY, TIMES_KEY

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
