"""Members of a sweep: config → blocks of members, one column per varied parameter.

Generated a block at a time, so a sweep of any size runs in bounded memory: scrambled
Sobol points and random numbers continue their sequence from block to block (the same
points as one call would give), grid members are their index unravelled, table members
are read from the CSV in chunks. A Latin hypercube and SALib's Saltelli design stratify
all their points at once, so they are generated whole (`WHOLE_DESIGN_LIMIT`).

Designs come from `scipy.stats.qmc` (scrambled Sobol, Latin hypercube) and SALib: well
tested, with seeds, rather than hand-written sequences. Importing `scipy.stats` costs about
0.6 s of CPU, the largest part of a sweep's start-up after JAX's import, for points that
are the same every time: the scrambled Sobol points of designs up to `SOBOL_CACHE_POINTS`
are kept in the cache directory (`runtime.cache_dir`), keyed by dimension, seed, length
and SciPy's version, and read back instead.
"""

from __future__ import annotations

import importlib.metadata
import io
import warnings
from collections.abc import Iterator

import numpy as np

from ..model.names import ALL_NAMES, physical_problems, suggest
from ..runtime import cache_dir, write_atomic
from .config import ConfigError, ParamSpec, SweepConfig

BLOCK = 65_536  # members per block: the unit of generation, validation and cost ordering
WHOLE_DESIGN_LIMIT = 20_000_000  # members of an lhs or Saltelli design (generated at once)
SOBOL_CACHE_POINTS = 2**18  # the longest Sobol design kept (8 MB for d = 4)


def _from_unit(spec: ParamSpec, u: np.ndarray) -> np.ndarray:
    """Points of [0, 1) → the parameter's values: through its inverse CDF (a range: the
    arithmetic below, kept as it was so that older sweeps keep their members bit for bit)."""
    if spec.dist is not None:
        return spec.marginal().ppf(u)
    if spec.scale == "log":
        low, high = np.log(spec.low), np.log(spec.high)
        return np.exp(low + u * (high - low))
    return spec.low + u * (spec.high - spec.low)


def _grid_values(spec: ParamSpec) -> np.ndarray:
    if spec.values is not None:
        return np.asarray(spec.values, dtype=float)
    if spec.count == 1:
        return np.asarray([spec.low if spec.scale == "linear" else np.sqrt(spec.low * spec.high)])
    return _from_unit(spec, np.linspace(0.0, 1.0, spec.count))


def _sobol(d: int, seed: int):
    from scipy.stats import qmc

    return qmc.Sobol(d=d, scramble=True, seed=seed)


def _sobol_block(sampler, n: int) -> np.ndarray:
    with warnings.catch_warnings():  # balance properties need 2^k points; any n still works
        warnings.simplefilter("ignore", UserWarning)
        return sampler.random(n)


def _sobol_points(n: int, d: int, seed: int) -> np.ndarray:
    """The first `n` points of `_sobol(d, seed)`, from the cache directory if there: a file
    holds the points up to a power of 2 (at least 1024), and any file as long or longer
    has the same first `n` points."""
    length = max(1024, 1 << (n - 1).bit_length())
    root = cache_dir()
    directory = None if root is None else root / "samples"
    name = f"sobol-d{d}-seed{seed}-{{}}-scipy{importlib.metadata.version('scipy')}.npy"
    if directory is not None and directory.is_dir():
        kept = {int(p.name.split("-")[3]): p for p in directory.glob(name.format("[0-9]*"))
                if p.name.split("-")[3].isdigit()}  # fmt: skip
        for size in sorted(k for k in kept if k >= n):
            try:
                points = np.load(kept[size])
                if points.shape == (size, d):
                    return points[:n]
            except (OSError, ValueError):
                pass  # damaged: generated again
    points = _sobol_block(_sobol(d, seed), length)
    if directory is not None:
        path = directory / name.format(length)
        buffer = io.BytesIO()
        np.save(buffer, points)
        try:
            directory.mkdir(parents=True, exist_ok=True)
            write_atomic(path, buffer.getvalue())
        except OSError:
            pass  # a read-only cache: generated each time
    return points[:n]


def unit_samples(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """n points in [0, 1)^d for the random, lhs and sobol designs (all at once)."""
    return np.concatenate([np.zeros((0, d)), *unit_blocks(method, n, d, seed, BLOCK)])


def unit_blocks(method: str, n: int, d: int, seed: int, block: int,
                extensions: tuple[int, ...] = ()) -> Iterator[np.ndarray]:  # fmt: skip
    """The points of `unit_samples`, `block` at a time (an lhs design: all at once).

    `extensions`: the sizes added to a Latin hypercube by `--extend`, each a design of its
    own (seeded from `seed` and its turn), after the `n - sum(extensions)` first points:
    a Latin hypercube of n points is not the start of one of more points, and redrawing a
    larger one would change the members already solved. Each part stays stratified; the
    union is an unstratified but unbiased sample. Sobol and random points need nothing
    of the kind: an extended sequence starts with the points it had.
    """
    if method == "lhs":
        from scipy.stats import qmc

        sizes = (n - sum(extensions), *extensions)
        for turn, size in enumerate(sizes):
            turn_seed = seed if turn == 0 else np.random.default_rng([seed, turn])
            yield qmc.LatinHypercube(d=d, seed=turn_seed).random(size)
        return
    if method == "random":
        rng = np.random.default_rng(seed)
        draw = lambda k: rng.random((k, d))  # noqa: E731 - the same stream, block by block
    elif n <= SOBOL_CACHE_POINTS:
        points = _sobol_points(n, d, seed)
        yield from (points[start : start + block] for start in range(0, n, block))
        return
    else:
        sampler = _sobol(d, seed)
        draw = lambda k: _sobol_block(sampler, k)  # noqa: E731
    for start in range(0, n, block):
        yield draw(min(block, n - start))


def salib_problem(config: SweepConfig) -> dict:
    """The SALib problem over the unit cube (log-scaled parameters are uniform in log)."""
    names = list(config.varied)
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def saltelli_unit_samples(config: SweepConfig) -> np.ndarray:
    """SALib's Sobol design (Saltelli's scheme, first and total order): N·(D + 2) points."""
    from SALib.sample import sobol as salib_sobol

    return salib_sobol.sample(salib_problem(config), config.n, calc_second_order=False,
                              seed=config.seed)  # fmt: skip


def _read_table(config: SweepConfig, chunksize: int | None = None):
    import pandas as pd

    try:
        reader = pd.read_csv(config.table_file, chunksize=chunksize)
        yield from ([reader] if chunksize is None else reader)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        message = f"cannot read {config.table_file}: {exc}"
        raise ConfigError(config.path, "sweep.file", message) from None


def _table_block(config: SweepConfig, table, start: int) -> dict[str, np.ndarray]:
    import pandas as pd

    out = {}
    for column in table.columns:
        if column not in ALL_NAMES:
            raise ConfigError(
                config.path, "sweep.file",
                f"column '{column}' of {config.table_file} is not a parameter{suggest(column)}",
            )  # fmt: skip
        values = pd.to_numeric(table[column], errors="coerce")
        if values.isna().any():
            row = start + int(np.flatnonzero(values.isna().to_numpy())[0])
            raise ConfigError(config.path, "sweep.file",
                              f"column '{column}' row {row}: not a number")  # fmt: skip
        out[column] = values.to_numpy(dtype=float)
    return out


def table_columns(config: SweepConfig) -> list[str]:
    """The parameters a table sweep varies: its CSV's columns."""
    import pandas as pd

    return list(pd.read_csv(config.table_file, nrows=0).columns)


def count(config: SweepConfig) -> int:
    """The number of members, without generating them."""
    if config.method == "table":
        with open(config.table_file, "rb") as f:
            rows = sum(1 for line in f if line.strip()) - 1
        if rows < 1:
            raise ConfigError(config.path, "sweep.file", f"{config.table_file} has no rows")
        return rows
    if config.sensitivity is not None and config.sensitivity.global_method == "sobol":
        return config.n * (len(config.params) + 2)
    return config.n


def blocks(config: SweepConfig, block: int = BLOCK) -> Iterator[dict[str, np.ndarray]]:
    """The members, `block` at a time: {"member": ids (int64), varied name: values}."""
    start = 0
    for values in _value_blocks(config, block):
        size = len(next(iter(values.values())))
        yield {"member": np.arange(start, start + size, dtype=np.int64), **values}
        start += size


def _value_blocks(config: SweepConfig, block: int) -> Iterator[dict[str, np.ndarray]]:
    specs = config.params
    if config.method == "table":
        start = 0
        for table in _read_table(config, chunksize=block):
            if table.empty:
                continue
            yield _table_block(config, table, start)
            start += len(table)
        return
    if config.method == "grid":
        grids = [_grid_values(spec) for spec in specs]
        shape = tuple(len(g) for g in grids)
        for start in range(0, config.n, block):
            index = np.unravel_index(np.arange(start, min(start + block, config.n)), shape)
            yield {spec.name: grids[j][index[j]] for j, spec in enumerate(specs)}
        return
    if config.sensitivity is not None and config.sensitivity.global_method == "sobol":
        units = [saltelli_unit_samples(config)]
    else:
        units = unit_blocks(config.method, config.n, len(specs), config.seed, block,
                            config.extensions)  # fmt: skip
    copula = config.copula()
    for u in units:
        for start in range(0, len(u), block):
            part = u[start : start + block]
            if copula is not None:  # pointwise: a member's point depends on its own only
                part = copula.apply(part)
            yield {spec.name: _from_unit(spec, part[:, j]) for j, spec in enumerate(specs)}


def check(config: SweepConfig, block: int = BLOCK) -> None:
    """Generate every member once and refuse, naming the first such member, one that is
    non-physical, or whose available stroke ends before a gate (its gate times would be
    NaN); before any work, in bounded memory like the sweep itself."""
    base = config.base_values()
    settings = config.simulation
    lowest_gate = max((lower for _, lower in settings.gates), default=None)
    for values in blocks(config, block):
        columns = {name: values[name] if name in values else base[name] for name in ALL_NAMES}
        problems = physical_problems(columns)
        first = int(values["member"][0])
        if problems:
            key = "sweep.file" if config.method == "table" else "params"
            raise ConfigError(config.path, key,
                              f"non-physical member: {_shift(problems[0], first)}")  # fmt: skip
        if lowest_gate is None:
            continue
        reach = settings.stop_fraction * np.asarray(columns["V0"]) / np.asarray(columns["A2"])
        reach = np.broadcast_to(reach, values["member"].shape)
        if (reach <= lowest_gate).any():
            i = int(np.flatnonzero(reach <= lowest_gate)[0])
            raise ConfigError(
                config.path, "simulation.gates",
                f"a gate at {lowest_gate:g} m lies beyond the available stroke of member "
                f"{first + i} (stop_fraction·V0/A2 = {reach[i]:.4g} m): its gate times would "
                "be NaN; move the gates up, or raise stop_fraction",
            )  # fmt: skip


def _shift(problem: str, first: int) -> str:
    """A problem message of a block, its member number made global."""
    marker = " at member "
    if marker in problem:
        head, _, tail = problem.partition(marker)
        number, _, rest = tail.partition(" ")
        return f"{head}{marker}{int(number) + first}{(' ' + rest) if rest else ''}"
    return f"{problem} at member {first}" if "at member" not in problem else problem


def members(config: SweepConfig):
    """Every member as one table (column `member`, then the varied parameters): for
    small sweeps and the Python API. Raises `ConfigError` for a non-physical member."""
    import pandas as pd

    count(config)  # a table without rows is refused here
    check(config)
    parts = [pd.DataFrame(b) for b in blocks(config)]
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame({"member": []})


def varied_names(config: SweepConfig) -> list[str]:
    """The varied parameters, in table order."""
    return table_columns(config) if config.method == "table" else list(config.varied)
