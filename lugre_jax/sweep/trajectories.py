"""Trajectories of a sweep's members: the `[output]` table, which members are saved, and
their files (`DIR/trajectories/`).

```toml
[output]
times = { start = 0.0, stop = 2.0, step = 0.005 }  # or a list: times = [0.1, 0.2, 0.5]
trajectories = 200            # an integer (a seeded subset), "all", or a list of member ids
variables = ["x", "v", "p2", "F"]   # of t, x, v, a, z, p2, F, Q (`simulate --out`'s names)
sensitivities = true          # d variable(t)/dθ for every θ of [sensitivity] wrt
seed = 0                      # the subset's seed (default: [sweep] seed)
```

The values come from inside the slot loop (`solver/saveat.py`). `DIR/trajectories/` is a
parquet dataset in long form, one row per member and grid time: `member`, `t`, then each
saved variable and each derivative (`d_v_d_m`, named as the table's derivative columns),
NaN after a member's run ended (the end of the stroke, its step budget). Each file holds
the members of one table part and has that part's name: it is written just before the
part, so a part's trajectories are on disk whenever the part is, and a trajectory file
without its part (a run interrupted between the two) is removed on `--resume`, its
members solved again; a file that cannot be read, or is missing where its part holds
saved members, is set aside with its part (`assemble.set_aside_damaged`), whose members
are solved again. Each file's footer lists its members (`MEMBERS_KEY`), so that
`results.open_trajectories` indexes 100,000 members without reading them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from .. import defaults
from ..config_io import ConfigError, check_keys, number
from ..solver.columns import derivative_name
from ..solver.saveat import VARIABLES

OUTPUT_KEYS = ("times", "trajectories", "variables", "sensitivities", "seed")
TIME_KEYS = ("start", "stop", "step")
MAX_TIMES = 100_000
MEMBERS_KEY = b"lugre_jax.members"  # parquet footer metadata: the file's members, in order
TIMES_KEY = b"lugre_jax.times"
DIRECTORY = "trajectories"


@dataclasses.dataclass(frozen=True)
class Output:
    """The `[output]` table: the grid `times` [s], which members (`trajectories`: "all",
    a count, or member ids), the saved `variables`, whether their `sensitivities` are
    saved, and the subset's `seed`."""

    times: tuple[float, ...]
    trajectories: str | int | tuple[int, ...]
    variables: tuple[str, ...]
    sensitivities: bool = False
    seed: int = 0
    # The default count is "up to 100": a sweep of fewer members saves them all, where a
    # count the user wrote that the sweep cannot meet is refused.
    at_most: bool = False

    def resolved(self) -> dict[str, Any]:
        out = dataclasses.asdict(self)
        out["times"] = list(self.times)
        if isinstance(self.trajectories, tuple):
            out["trajectories"] = list(self.trajectories)
        return out

    def names(self, wrt: tuple[str, ...]) -> list[str]:
        """The value columns of a trajectory file: each variable, then its derivatives."""
        derivatives = wrt if self.sensitivities else ()
        return [*self.variables,
                *(derivative_name(v, p) for v in self.variables for p in derivatives)]  # fmt: skip

    @classmethod
    def from_resolved(cls, resolved: dict[str, Any]) -> Output:
        """The `Output` whose `resolved()` this is (as run.json and the manifest hold it)."""
        which = resolved["trajectories"]
        return cls(**{**resolved, "times": tuple(resolved["times"]),
                      "variables": tuple(resolved["variables"]),
                      "trajectories": tuple(which) if isinstance(which, list) else which})

    def saved(self, members: int, path="<config>") -> np.ndarray | None:
        """The ids of the saved members of a sweep of `members` (None: all), sorted;
        refuses ids the sweep does not have."""
        if self.trajectories == "all":
            return None
        if isinstance(self.trajectories, int):
            if self.trajectories >= members and self.at_most:
                return None
            if self.trajectories > members:
                raise ConfigError(path, "output.trajectories", f"{self.trajectories} "
                                  f"trajectories asked for, but the sweep has {members} "
                                  "members (use \"all\")")  # fmt: skip
            rng = np.random.default_rng(self.seed)
            return np.sort(rng.choice(members, self.trajectories, replace=False))
        ids = np.asarray(self.trajectories, dtype=np.int64)
        if ids.max() >= members:
            raise ConfigError(path, "output.trajectories", f"member {int(ids.max())} asked "
                              f"for, but the sweep has members 0 to {members - 1}")  # fmt: skip
        return np.sort(ids)


def parse_output(path, table: Any, t1: float, sensitivity, seed: int) -> Output:
    """The `[output]` table, checked (one `ConfigError` per problem, before any work)."""
    if not isinstance(table, dict):
        raise ConfigError(path, "output", "must be a table")
    check_keys(path, "output.", table, OUTPUT_KEYS)
    if "times" not in table:
        raise ConfigError(path, "output.times", "[output] needs times: "
                          "{ start = 0.0, stop = 2.0, step = 0.005 } or a list")  # fmt: skip
    times = _times(path, table["times"], t1)
    variables = table.get("variables", list(defaults.OUTPUT["variables"]))
    if not isinstance(variables, list) or not variables:
        raise ConfigError(path, "output.variables", f"must be a list of {', '.join(VARIABLES)}")
    for name in variables:
        if name not in VARIABLES:
            raise ConfigError(path, "output.variables", f"unknown variable {name!r}; "
                              f"one of {', '.join(VARIABLES)}")  # fmt: skip
    # t is the grid itself (the `t` column), not a saved variable.
    variables = tuple(v for v in VARIABLES[1:] if v in variables)
    if not variables:
        raise ConfigError(path, "output.variables", "name a variable besides t")
    sensitivities = table.get("sensitivities", False)
    if not isinstance(sensitivities, bool):
        raise ConfigError(path, "output.sensitivities", f"must be true or false, got "
                          f"{sensitivities!r}")  # fmt: skip
    if sensitivities and sensitivity is None:
        raise ConfigError(path, "output.sensitivities", "needs a [sensitivity] table (its wrt "
                          "names the parameters)")  # fmt: skip
    which = table.get("trajectories", defaults.OUTPUT["trajectories"])
    if which == "all":
        pass
    elif isinstance(which, list):
        ids = [number(path, "output.trajectories", m, integer=True) for m in which]
        if not ids or min(ids) < 0 or len(set(ids)) != len(ids):
            raise ConfigError(path, "output.trajectories", "member ids must be distinct "
                              "whole numbers ≥ 0")  # fmt: skip
        which = tuple(sorted(ids))
    else:
        which = number(path, "output.trajectories", which, integer=True)
        if which < 1:
            raise ConfigError(path, "output.trajectories", f"must be at least 1, \"all\" or "
                              f"a list of member ids, got {which}")  # fmt: skip
    subset_seed = number(path, "output.seed", table.get("seed", seed), integer=True)
    return Output(times, which, variables, sensitivities, int(subset_seed),
                  at_most="trajectories" not in table)


def _times(path, value: Any, t1: float) -> tuple[float, ...]:
    key = "output.times"
    if isinstance(value, dict):
        check_keys(path, key + ".", value, TIME_KEYS)
        missing = [k for k in TIME_KEYS if k not in value]
        if missing:
            raise ConfigError(path, key, f"needs start, stop and step (missing {missing[0]})")
        start, stop, step = (number(path, f"{key}.{k}", value[k]) for k in TIME_KEYS)
        if not step > 0:
            raise ConfigError(path, key + ".step", f"must be positive, got {step}")
        if stop < start:
            raise ConfigError(path, key, f"stop ({stop}) is before start ({start})")
        count = math.floor((stop - start) / step * (1 + 1e-12)) + 1
        if count > MAX_TIMES:
            raise ConfigError(path, key, f"{count} times; at most {MAX_TIMES}")
        times = start + step * np.arange(count)
    elif isinstance(value, list) and value:
        times = np.asarray([number(path, key, t) for t in value])
        if np.any(np.diff(times) <= 0):
            raise ConfigError(path, key, "times must be increasing")
        if len(times) > MAX_TIMES:
            raise ConfigError(path, key, f"{len(times)} times; at most {MAX_TIMES}")
    else:
        raise ConfigError(path, key, "must be { start, stop, step } or a list of times")
    if times[0] < 0 or times[-1] > t1 * (1 + 1e-12):
        raise ConfigError(path, key, f"times must lie in [0, t1] = [0, {t1}], got "
                          f"{times[0]:g} to {times[-1]:g}")  # fmt: skip
    return tuple(float(t) for t in np.minimum(times, t1))


# Bytes of saved trajectories a loop call may hold (its output buffer, `Finished`): a
# sweep that saves them solves segments of at most as many members as fit, so that a
# worker's memory does not grow with the grid. A worker holds about four copies of it at
# its peak (XLA's loop, the host copy of the saved members, the pickled reply), so 8 MiB
# keeps a worker within 1.2× of a plain sweep's (`benchmarks/memory.py --trajectories`).
BUFFER_BYTES = 8 * 2**20


def subset_width(saved: int, width: int) -> int:
    """The slots of the loop that solves a saved subset: enough for the default pool's
    share of it (a multiple of 32, at most `width`). A loop's iteration costs every slot
    its work, filled or not, so 100 members in 256 slots drain at the cost of 256. It
    depends on the subset alone, not on the workers, so a member's results do not."""
    share = -(-saved // defaults.EXECUTION["workers"])
    return min(width, max(32, -(-share // 32) * 32))


def segment_limit(output: Output, wrt: int, width: int) -> int:
    """The most members of a segment whose call's saved trajectories fit `BUFFER_BYTES`
    (the call's buffer holds a segment and the slots' members), at least `width`."""
    copies = 1 + (wrt if output.sensitivities else 0)
    per_member = 8 * len(output.variables) * len(output.times) * copies
    return max(width, BUFFER_BYTES // per_member - width)


# --- files ------------------------------------------------------------------------------


def write(path: Path, member: np.ndarray, times: np.ndarray, data: dict[str, np.ndarray]):
    """One trajectory file: `data` maps names to (members, times) arrays (long form)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ..runtime import atomic_path
    from .store import writing

    n, g = len(member), len(times)
    columns = {"member": np.repeat(np.asarray(member, np.int64), g),
               "t": np.tile(np.asarray(times, np.float64), n)}  # fmt: skip
    columns.update({name: np.asarray(v, np.float64).reshape(-1) for name, v in data.items()})
    table = pa.table(columns)
    table = table.replace_schema_metadata({
        MEMBERS_KEY: json.dumps(np.asarray(member).tolist()).encode(),
        TIMES_KEY: str(g).encode(),
    })  # fmt: skip
    with writing(path):
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            pq.write_table(table, tmp)


def file_problem(path: Path, members: np.ndarray, names: list[str],
                 n_times: int) -> str | None:  # fmt: skip
    """Why `path` is not a whole trajectory file of `members` (any order) with the value
    columns `names` on `n_times` times, in a few words (None: it is). Reads every page:
    a file is a table part's size."""
    from .store import read_checked

    table, reason = read_checked(path)
    if reason is not None:
        return reason
    metadata = table.schema.metadata or {}
    try:
        listed = np.asarray(json.loads(metadata[MEMBERS_KEY]), np.int64)
        times = int(metadata[TIMES_KEY])
    except (KeyError, ValueError, TypeError):
        return "damaged, not a trajectory file of lugre_jax (no list of its members)"
    if missing := [n for n in ("member", "t", *names) if n not in table.column_names]:
        return f"not a trajectory file of this sweep (no column {missing[0]})"
    if times != n_times or table.num_rows != len(listed) * n_times:
        return f"damaged: {table.num_rows} rows, not {len(listed)} members × {n_times} times"
    if sorted(listed.tolist()) != sorted(np.asarray(members).tolist()):
        return "not the trajectories of its part's members"
    return None


def drop_orphans(root: Path) -> list[Path]:
    """Remove the trajectory files whose table part is not there (a run interrupted
    between the two writes, or a part set aside as damaged): their members are solved
    again. Returns what was removed."""
    directory = root / DIRECTORY
    if not directory.is_dir():
        return []
    from .store import SweepStore

    removed = []
    for path in sorted(directory.glob("*.parquet")):
        if not (root / "parts" / path.name).exists():
            if path.is_dir():  # not a file of ours: kept aside
                SweepStore(root).set_aside(path)
            else:
                path.unlink()
            removed.append(path)
    return removed
