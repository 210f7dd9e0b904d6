"""Members of a sweep: config → a table with one row per member, one column per parameter.

Sampling uses `scipy.stats.qmc` (scrambled Sobol, Latin hypercube): well-tested designs with
seeds, rather than hand-written sequences.
"""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pandas as pd
from scipy.stats import qmc

from ..model.params import ALL_NAMES, physical_problems, suggest
from .config import ConfigError, ParamSpec, SweepConfig


def _from_unit(spec: ParamSpec, u: np.ndarray) -> np.ndarray:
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


def unit_samples(method: str, n: int, d: int, seed: int) -> np.ndarray:
    """n points in [0, 1)^d for the random, lhs and sobol designs."""
    if method == "random":
        return np.random.default_rng(seed).random((n, d))
    if method == "lhs":
        return qmc.LatinHypercube(d=d, seed=seed).random(n)
    sobol = qmc.Sobol(d=d, scramble=True, seed=seed)
    if n & (n - 1) == 0:
        return sobol.random_base2(int(np.log2(n)))
    with warnings.catch_warnings():  # balance properties need 2^k points; any n still works
        warnings.simplefilter("ignore", UserWarning)
        return sobol.random(n)


def salib_problem(config: SweepConfig) -> dict:
    """The SALib problem over the unit cube (log-scaled parameters are uniform in log)."""
    names = list(config.varied)
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def saltelli_unit_samples(config: SweepConfig) -> np.ndarray:
    """SALib's Sobol design (Saltelli's scheme, first and total order): N·(D + 2) points."""
    from SALib.sample import sobol as salib_sobol

    return salib_sobol.sample(salib_problem(config), config.n, calc_second_order=False,
                              seed=config.seed)  # fmt: skip


def _read_table(config: SweepConfig) -> pd.DataFrame:
    try:
        table = pd.read_csv(config.table_file)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        message = f"cannot read {config.table_file}: {exc}"
        raise ConfigError(config.path, "sweep.file", message) from None
    if table.empty:
        raise ConfigError(config.path, "sweep.file", f"{config.table_file} has no rows")
    for column in table.columns:
        if column not in ALL_NAMES:
            raise ConfigError(
                config.path, "sweep.file",
                f"column '{column}' of {config.table_file} is not a parameter{suggest(column)}",
            )  # fmt: skip
        values = pd.to_numeric(table[column], errors="coerce")
        if values.isna().any():
            row = int(np.flatnonzero(values.isna().to_numpy())[0])
            raise ConfigError(config.path, "sweep.file",
                              f"column '{column}' row {row}: not a number")  # fmt: skip
        table[column] = values.astype(float)
    return table


def members(config: SweepConfig) -> pd.DataFrame:
    """The members of a sweep, validated: column `member` (0..N-1) and the varied parameters.

    Raises `ConfigError` if any member is non-physical (naming the member).
    """
    if config.method == "table":
        table = _read_table(config)
    elif config.method == "grid":
        grids = [_grid_values(spec) for spec in config.params]
        rows = np.array(list(itertools.product(*grids)), dtype=float)
        table = pd.DataFrame(rows, columns=list(config.varied))
    elif config.sensitivity is not None and config.sensitivity.global_method == "sobol":
        u = saltelli_unit_samples(config)
        table = pd.DataFrame(
            {spec.name: _from_unit(spec, u[:, j]) for j, spec in enumerate(config.params)}
        )
    else:
        u = unit_samples(config.method, config.n, len(config.params), config.seed)
        table = pd.DataFrame(
            {spec.name: _from_unit(spec, u[:, j]) for j, spec in enumerate(config.params)}
        )
    table.insert(0, "member", np.arange(len(table), dtype=np.int64))
    _check_physical(config, table)
    return table


def varied_names(table: pd.DataFrame) -> list[str]:
    return [c for c in table.columns if c != "member"]


def _check_physical(config: SweepConfig, table: pd.DataFrame) -> None:
    base = config.base_params()
    values = {name: table[name].to_numpy() if name in table else getattr(base, name)
              for name in ALL_NAMES}  # fmt: skip
    problems = physical_problems(values)
    if problems:
        key = "sweep.file" if config.method == "table" else "params"
        raise ConfigError(config.path, key, f"non-physical member: {problems[0]}")
