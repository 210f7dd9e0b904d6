"""Sweep configuration: a TOML file → a validated, resolved `SweepConfig`.

Every check happens here, before any work or any file is written; a problem raises
`ConfigError` with the file and the key it concerns.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from pathlib import Path
from typing import Any

from .. import defaults
from ..config_io import (
    SIMULATION_KEYS,
    ConfigError,
    check_keys,
    choice,
    from_table,
    number,
    parse_shared,
    read_toml,
    readable,
    strings,
)
from ..model.names import ALL_NAMES, DEFAULTS, suggest
from ..solver.columns import DERIVED_METRICS, NOT_DIFFERENTIABLE, metric_names
from ..solver.settings import SolverSettings
from ..uq import distributions as dists
from ..uq import tables
from ..uq.copula import CorrelationError, validate_pairs

METHODS = ("grid", "random", "lhs", "sobol", "table")
SCALES = tables.SCALES
ORDERS = ("cost", "none")
BATCHING = ("slots",)
# Values of `[execution] batching` that were removed: what the ConfigError says instead.
REMOVED_BATCHING = {"chunks": "was removed (the chunked engine); use 'slots', the default, "
                    "which runs execution.width members at once"}

_TABLES = ("sweep", "base", "params", "simulation", "execution", "sensitivity", "correlation",
           "spec", "output")
_SWEEP_KEYS = ("method", "n", "seed", "file")
_PARAM_KEYS = ("dist", "low", "high", "scale", "values", "count", "mean", "sd", "median",
               "sigma", "mode")  # fmt: skip
# Methods that draw points in the unit cube (mapped through each parameter's inverse CDF)
# and can be extended by `--extend` (`sweep/extend.py`).
DRAWN = ("random", "lhs", "sobol")
_SIMULATION_KEYS = SIMULATION_KEYS
_EXECUTION_KEYS = ("batching", "width", "segment", "chunk_size", "workers", "order",
                   "retry_max_steps")  # fmt: skip
_SENSITIVITY_KEYS = ("metrics", "wrt", "global")
GLOBAL_METHODS = ("sobol",)
RETRY_WIDTH = 16  # slots of the second pass (members out of steps): few members, slow ones
RETRY_SEGMENT = 256


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """How one parameter varies: a range (low, high, scale), explicit grid values, or a
    distribution `dist` (None: uniform on the range) with its keys (docs/sweeps.md)."""

    name: str
    low: float | None = None
    high: float | None = None
    scale: str = "linear"
    values: tuple[float, ...] | None = None
    count: int | None = None
    dist: str | None = None
    mean: float | None = None
    sd: float | None = None
    median: float | None = None
    sigma: float | None = None
    mode: float | None = None

    def marginal(self) -> dists.Marginal:
        """The parameter's distribution (a range is uniform, or log-uniform)."""
        dist = self.dist or "uniform"
        return dists.make(dist, {k: getattr(self, k) for k in dists.KEYS[dist]}, self.scale)


@dataclasses.dataclass(frozen=True)
class Limit:
    """A spec on a metric: `low <= metric <= high` (either bound may be absent)."""

    metric: str
    low: float | None = None
    high: float | None = None


@dataclasses.dataclass(frozen=True)
class Execution:
    """How the members are run (the defaults: `defaults.EXECUTION`, measured in
    docs/performance.md).

    - `batching`: "slots" (continuous batching: `width` slots, each refilled with the next
      member as soon as its member ends), the only engine; `chunk_size`, the size of the
      chunked one that was removed, stays at its default so that a config's hash (and
      the sweeps it names, `--resume`) stays what it was.
    - `segment`: members handed to a worker at once (its results are saved per segment).
    - `workers`: worker processes; 0 solves in this process.
    - `order`: "cost": the most expensive members (predicted) first; "none": as generated.
    - `retry_max_steps`: step budget of the second pass for members that hit
      `simulation.max_steps` in the first pass (0 = no retry).
    """

    batching: str = defaults.EXECUTION["batching"]
    width: int = defaults.EXECUTION["width"]
    segment: int = defaults.EXECUTION["segment"]
    chunk_size: int = defaults.EXECUTION["chunk_size"]
    workers: int = defaults.EXECUTION["workers"]
    order: str = defaults.EXECUTION["order"]
    retry_max_steps: int = defaults.EXECUTION["retry_max_steps"]


@dataclasses.dataclass(frozen=True)
class Sensitivity:
    """Local derivatives of `metrics` with respect to `wrt`, for every member (autodiff).

    `global_method = "sobol"`: the members are SALib's Saltelli design for Sobol indices
    (`n` is then the base sample count N, a power of 2, and the sweep has N·(D + 2)
    members), analysed after the sweep.
    """

    metrics: tuple[str, ...]
    wrt: tuple[str, ...]
    global_method: str | None = None


@dataclasses.dataclass(frozen=True)
class SweepConfig:
    path: str
    method: str
    n: int
    seed: int
    params: tuple[ParamSpec, ...]
    base: dict[str, float]
    simulation: SolverSettings
    execution: Execution
    table_file: str | None = None
    table_sha256: str | None = None
    sensitivity: Sensitivity | None = None
    correlation: tuple[tuple[str, str, float], ...] = ()
    spec: tuple[Limit, ...] = ()
    # Members added by `--extend`, in turn (the last `sum(extensions)` of `n`): a Latin
    # hypercube is not the start of a longer one, so each extension is a design of its own.
    extensions: tuple[int, ...] = ()
    # `[output]`: trajectories saved on a time grid (`trajectories.Output`), or None.
    output: Any = None

    def copula(self):
        """The Gaussian copula of `[correlation]`, or None for independent inputs."""
        return validate_pairs(self.correlation, self.varied) if self.correlation else None

    @property
    def varied(self) -> tuple[str, ...]:
        return tuple(spec.name for spec in self.params)

    def base_params(self):
        """The shared parameters as a `Params` (imports JAX; `base_values` does not)."""
        from ..model.params import Params

        return Params.from_mapping(self.base)

    def base_values(self) -> dict[str, float]:
        """Every parameter's value shared by all members: Table 1 with `[base]` applied."""
        return {**DEFAULTS, **self.base}

    def resolved(self) -> dict[str, Any]:
        """Everything that determines the results, as plain JSON-able data (keys of the
        newer tables only where they are used: the hash of an older config stays)."""
        sim = dataclasses.asdict(self.simulation)
        sim["gates"] = [list(g) for g in self.simulation.gates]
        extra: dict[str, Any] = {}
        if self.correlation:
            extra["correlation"] = [list(pair) for pair in self.correlation]
        if self.spec:
            extra["spec"] = {s.metric: {"low": s.low, "high": s.high} for s in self.spec}
        if self.extensions:
            extra["extensions"] = list(self.extensions)
        if self.output is not None:
            extra["output"] = self.output.resolved()
        return {
            "sweep": {"method": self.method, "n": self.n, "seed": self.seed,
                      "file": self.table_file, "file_sha256": self.table_sha256},
            "base": dict(self.base),
            "params": {s.name: {k: v for k, v in dataclasses.asdict(s).items()
                                if k != "name" and v is not None} for s in self.params},
            "simulation": sim,
            "execution": dataclasses.asdict(self.execution),
            "sensitivity": None if self.sensitivity is None else {
                "metrics": list(self.sensitivity.metrics), "wrt": list(self.sensitivity.wrt),
                "global": self.sensitivity.global_method},
            **extra,
        }  # fmt: skip

    def sha256(self) -> str:
        """Hash of what determines the values of the results (not how they are run).

        `workers` and `segment` are left out: they change where and in which calls members
        run, not their values; so is `[spec]`, which changes only the summary. Extensions
        count only for a Latin hypercube: an extended Sobol or random sweep has the same
        members as a new one of as many (the start of the same sequence).
        """
        resolved = self.resolved()
        for key in ("workers", "segment"):
            resolved["execution"].pop(key)
        resolved.pop("spec", None)
        if self.method != "lhs":
            resolved.pop("extensions", None)
        text = json.dumps(resolved, sort_keys=True, default=str)
        return hashlib.sha256(text.encode()).hexdigest()


def _param_spec(path, name: str, table: Any, method: str) -> ParamSpec:
    key = f"params.{name}"
    if name not in ALL_NAMES:
        raise ConfigError(path, key, f"unknown parameter{suggest(name)}")
    if not isinstance(table, dict):
        raise ConfigError(path, key, "must be a table with low/high (or values, or dist)")
    check_keys(path, f"{key}.", table, _PARAM_KEYS)
    scale = from_table(path, key, tables.scale, table)
    if tables.names_a_distribution(table):
        return _distribution_spec(path, name, table, method)
    if "values" in table:
        values = table["values"]
        if method != "grid":
            raise ConfigError(path, f"{key}.values", "explicit values are for method = 'grid'")
        if not isinstance(values, list) or not values:
            raise ConfigError(path, f"{key}.values", "must be a non-empty list of numbers")
        nums = tuple(number(path, f"{key}.values", v) for v in values)
        return ParamSpec(name=name, values=nums, scale=scale)
    _only_keys(path, key, table, "the range of a uniform parameter",
               ("low", "high", "scale", "count"))  # fmt: skip
    for bound in ("low", "high"):
        if bound not in table:
            raise ConfigError(path, f"{key}.{bound}", "is missing")
    low = number(path, f"{key}.low", table["low"])
    high = number(path, f"{key}.high", table["high"])
    if not low < high:
        raise ConfigError(path, key, f"low must be below high, got low = {low:g}, high = {high:g}")
    if scale == "log" and low <= 0:
        raise ConfigError(path, f"{key}.low", f"log scale needs low > 0, got {low:g}")
    count = None
    if method == "grid":
        if "count" not in table:
            raise ConfigError(path, f"{key}.count", "grid needs values = [...] or count = K")
        count = number(path, f"{key}.count", table["count"], integer=True)
        if count < 1:
            raise ConfigError(path, f"{key}.count", f"must be at least 1, got {count}")
    elif "count" in table:
        raise ConfigError(path, f"{key}.count", "count is for method = 'grid'")
    return ParamSpec(name=name, low=low, high=high, scale=scale, count=count)


def _only_keys(path, key: str, table: dict, what: str, allowed: tuple[str, ...]) -> None:
    for extra in table:
        if extra not in allowed and extra != "dist":
            raise ConfigError(path, f"{key}.{extra}", f"is not a key of {what} (its keys: "
                              f"{', '.join(allowed)})")  # fmt: skip


def _distribution_spec(path, name: str, table: dict, method: str) -> ParamSpec:
    """`[params.NAME]` with `dist` (read by `uq.tables`), for the methods that draw."""
    key = f"params.{name}"
    read = from_table(path, key, tables.read, table, name)
    if method not in DRAWN:
        raise ConfigError(path, f"{key}.dist", f"distributions are for the methods that draw "
                          f"points ({', '.join(DRAWN)}), not method = '{method}'")  # fmt: skip
    return ParamSpec(name=name, scale=read.scale, dist=read.dist, **read.values)


LIMITS = (("width", 8, 4096), ("segment", 1, 65_536), ("workers", 0, 1024),
          ("retry_max_steps", 0, 10_000_000))  # fmt: skip


def _execution(path, table: dict) -> Execution:
    check_keys(path, "execution.", table, _EXECUTION_KEYS)
    kw: dict[str, Any] = {}
    if "batching" in table:
        value = table["batching"]
        kw["batching"] = (value if isinstance(value, str) and value in REMOVED_BATCHING
                          else choice(path, "execution.batching", value, BATCHING))  # fmt: skip
    # Upper bounds: what one worker holds at once (slots, a segment's rows) must stay a
    # small share of a machine's memory.
    for key, minimum, maximum in LIMITS:
        if key in table:
            kw[key] = number(path, f"execution.{key}", table[key], integer=True)
            if not minimum <= kw[key] <= maximum:
                message = f"must lie in {minimum}..{maximum:_}, got {kw[key]:_}"
                raise ConfigError(path, f"execution.{key}", message)
    if "order" in table:
        kw["order"] = choice(path, "execution.order", table["order"], ORDERS)
    # The chunked engine's size would be silently ignored by the slot loop: refused.
    batching = kw.get("batching", defaults.EXECUTION["batching"])
    if batching == "slots" and "chunk_size" in table:
        raise ConfigError(path, "execution.chunk_size", "sized batching = 'chunks', which "
                          "was removed; the slot loop runs execution.width members at "
                          "once")  # fmt: skip
    if batching in REMOVED_BATCHING:
        # With the slot loop's size beside it, that is named (as before the removal).
        key, what = ("width", f"is not used with batching = '{batching}', which") \
            if "width" in table else ("batching", f"'{batching}'")  # fmt: skip
        raise ConfigError(path, f"execution.{key}", f"{what} {REMOVED_BATCHING[batching]}")
    return Execution(**kw)


def _sensitivity(path, table: dict, settings: SolverSettings, method: str, varied, table_file):
    check_keys(path, "sensitivity.", table, _SENSITIVITY_KEYS)
    allowed = tuple(m for m in metric_names(settings) if m not in NOT_DIFFERENTIABLE)
    metrics = strings(path, "sensitivity.metrics",
                      table.get("metrics", list(defaults.SENSITIVITY["metrics"])),
                      "metric names")  # fmt: skip
    for name in metrics:
        choice(path, "sensitivity.metrics", name, allowed)
    if "wrt" in table:
        wrt = strings(path, "sensitivity.wrt", table["wrt"], "parameters")
        for name in wrt:
            if name not in ALL_NAMES:
                raise ConfigError(
                    path, "sensitivity.wrt", f"unknown parameter '{name}'{suggest(name)}"
                )
    elif method == "table":
        import pandas as pd

        wrt = list(pd.read_csv(table_file, nrows=0).columns)
    else:
        wrt = list(varied)
    global_method = table.get("global")
    if global_method is not None:
        choice(path, "sensitivity.global", global_method, GLOBAL_METHODS)
        if method != "sobol":
            raise ConfigError(path, "sensitivity.global", "global = 'sobol' needs method = 'sobol'")
    return Sensitivity(tuple(metrics), tuple(dict.fromkeys(wrt)), global_method)


def _correlation(path, table: Any, method: str, varied: tuple[str, ...]):
    """`[correlation] pairs = [[name, name, ρ], ...]`: Spearman correlations of varied
    parameters (a Gaussian copula, `uq/copula.py`)."""
    if table is None:
        return ()
    check_keys(path, "correlation.", table, ("pairs",))
    if method not in DRAWN:
        raise ConfigError(path, "correlation", f"correlated inputs are for the methods that "
                          f"draw points ({', '.join(DRAWN)}), not method = '{method}'")  # fmt: skip
    pairs = table.get("pairs")
    shape_ok = isinstance(pairs, list) and pairs and all(
        isinstance(p, list) and len(p) == 3 and isinstance(p[0], str) and isinstance(p[1], str)
        for p in pairs)  # fmt: skip
    if not shape_ok:
        raise ConfigError(path, "correlation.pairs", "must be a non-empty list of "
                          "[name, name, rho] triples, e.g. [[\"m\", \"E\", 0.6]]")  # fmt: skip
    triples = [(a, b, number(path, "correlation.pairs", rho)) for a, b, rho in pairs]
    try:
        validate_pairs(triples, varied)
    except CorrelationError as exc:
        raise ConfigError(path, "correlation.pairs", str(exc)) from None
    return tuple(triples)


def _spec(path, table: Any, settings: SolverSettings) -> tuple[Limit, ...]:
    """`[spec.METRIC] low = …, high = …`: limits whose probability the summary reports."""
    if table is None:
        return ()
    allowed = metric_names(settings) + DERIVED_METRICS
    limits = []
    for metric, bounds in table.items():
        key = f"spec.{metric}"
        choice(path, key, metric, tuple(m for m in allowed if m != "settled"))
        if not isinstance(bounds, dict):
            raise ConfigError(path, key, "must be a table with low and/or high")
        check_keys(path, f"{key}.", bounds, ("low", "high"))
        if not bounds:
            raise ConfigError(path, key, "needs low, high or both")
        low = number(path, f"{key}.low", bounds["low"]) if "low" in bounds else None
        high = number(path, f"{key}.high", bounds["high"]) if "high" in bounds else None
        if low is not None and high is not None and not low < high:
            raise ConfigError(path, key, f"low must be below high, got low = {low:g}, "
                              f"high = {high:g}")  # fmt: skip
        limits.append(Limit(metric, low, high))
    return tuple(limits)


def load_config(path: str | Path, overrides: dict[str, Any] | None = None) -> SweepConfig:
    """Read and validate a sweep config (TOML).

    `overrides` maps dotted keys (e.g. `"execution.workers"`, `"params.m.low"`) to values
    that replace the file's or add to them, checked as the file's are
    (`config_io.apply_overrides`; the CLI's `--set KEY=VALUE`).
    """
    path = Path(path)
    return parse_config(read_toml(path, overrides), path)


def parse_config(raw: dict[str, Any], path: str | Path = "<config>") -> SweepConfig:
    path = Path(path)
    check_keys(path, "", raw, _TABLES)
    for table in _TABLES:
        if table in raw and not isinstance(raw[table], dict):
            raise ConfigError(path, table, "must be a table")
    sweep = raw.get("sweep", {})
    check_keys(path, "sweep.", sweep, _SWEEP_KEYS)
    method = choice(path, "sweep.method", sweep.get("method", defaults.SWEEP["method"]), METHODS)
    seed = number(path, "sweep.seed", sweep.get("seed", defaults.SWEEP["seed"]), integer=True)
    if not 0 <= seed < 2**63:
        raise ConfigError(path, "sweep.seed", f"must be a whole number ≥ 0, got {seed}")

    base, simulation = parse_shared(path, raw)
    specs = tuple(_param_spec(path, name, t, method) for name, t in raw.get("params", {}).items())
    table_file = table_sha = None
    if method == "table":
        if specs:
            raise ConfigError(path, "params", "method = 'table' takes its members from the file")
        if not isinstance(sweep.get("file"), str) or not sweep["file"]:
            raise ConfigError(path, "sweep.file", "method = 'table' needs file = 'points.csv'")
        table_path = (path.parent / sweep["file"]).resolve()
        readable(path, "sweep.file", table_path)
        table_file = str(table_path)
        table_sha = hashlib.sha256(table_path.read_bytes()).hexdigest()
    elif not specs:
        raise ConfigError(path, "params", "no parameter varies: add a [params.NAME] table")
    elif "file" in sweep:
        raise ConfigError(path, "sweep.file", "file is for method = 'table'")

    if method == "grid":
        n = math.prod(len(s.values) if s.values else s.count for s in specs)
        if "n" in sweep and number(path, "sweep.n", sweep["n"], integer=True) != n:
            raise ConfigError(path, "sweep.n", f"grid has {n} members (product of counts), "
                              f"got n = {sweep['n']}")  # fmt: skip
    elif method == "table":
        if "n" in sweep:
            raise ConfigError(path, "sweep.n", "a table sweep has one member per row of its "
                              "file: leave out n (or shorten the file)")  # fmt: skip
        n = 0  # known once the file is read (sampling.members)
    else:
        if "n" not in sweep:
            raise ConfigError(path, "sweep.n", f"method = '{method}' needs n (members)")
        n = number(path, "sweep.n", sweep["n"], integer=True)
        if n < 1:
            raise ConfigError(path, "sweep.n", f"must be at least 1, got {n}")

    varied = tuple(s.name for s in specs)
    correlation = _correlation(path, raw.get("correlation"), method, varied)
    sensitivity = None
    if "sensitivity" in raw:
        sensitivity = _sensitivity(path, raw["sensitivity"], simulation, method, varied, table_file)
        if sensitivity.global_method == "sobol" and n & (n - 1):
            raise ConfigError(path, "sweep.n", f"global = 'sobol' needs n = a power of 2 "
                              f"(the base sample count N), got {n}")  # fmt: skip
        if sensitivity.global_method == "sobol" and correlation:
            raise ConfigError(path, "sensitivity.global", "Sobol indices assume independent "
                              "inputs, and [correlation] makes them dependent: leave out global "
                              "(the report's rank correlations, swings and elasticities stay "
                              "meaningful) or the correlations")  # fmt: skip
    execution = _execution(path, raw.get("execution", {}))
    output = None
    if "output" in raw:
        from .trajectories import parse_output

        output = parse_output(path, raw["output"], simulation.t1, sensitivity, seed)
    return SweepConfig(
        path=str(path),
        method=method,
        n=n,
        seed=seed,
        params=specs,
        base=base,
        simulation=simulation,
        execution=execution,
        table_file=table_file,
        table_sha256=table_sha,
        sensitivity=sensitivity,
        correlation=correlation,
        spec=_spec(path, raw.get("spec"), simulation),
        output=output,
    )
