"""A robust design's TOML read and checked: the design variables, the objective, the
chance constraints and the common members' distributions (a sweep's `[params]`)."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

from ...config_io import ConfigError, check_keys, choice, number, parameter_tables
from ...model.names import SIGNS
from ...solver.columns import DERIVED_METRICS, NOT_DIFFERENTIABLE, metric_names
from ...sweep.config import SweepConfig, parse_config

_TOP_KEYS = ("design", "params", "correlation", "base", "simulation", "execution")
_DESIGN_KEYS = ("kind", "members", "seed", "method", "vars", "objective", "constraint",
                "max_iterations", "validation_members", "smoothing")  # fmt: skip
_VAR_KEYS = ("low", "high", "start")
_QUANTILE = re.compile(r"^p(\d\d)$")
STATS_HELP = "mean, sd, mean+2sd, or a quantile p01..p99"


@dataclasses.dataclass(frozen=True)
class Variable:
    """A design variable: bounds, start, and scaled to [0, 1] (in log where low > 0)."""

    name: str
    low: float
    high: float
    start: float

    @property
    def log(self) -> bool:
        return self.low > 0

    def to_unit(self, value: float) -> float:
        if self.log:
            return math.log(value / self.low) / math.log(self.high / self.low)
        return (value - self.low) / (self.high - self.low)

    def from_unit(self, x: float) -> float:
        if self.log:
            return self.low * math.exp(x * math.log(self.high / self.low))
        return self.low + x * (self.high - self.low)

    def dvalue_dunit(self, x: float) -> float:
        if self.log:
            return self.from_unit(x) * math.log(self.high / self.low)
        return self.high - self.low


@dataclasses.dataclass(frozen=True)
class Objective:
    sense: str  # "minimize" or "target"
    metric: str
    stat: str
    value: float | None = None  # target only


@dataclasses.dataclass(frozen=True)
class Constraint:
    metric: str
    low: float | None
    high: float | None
    probability: float


@dataclasses.dataclass(frozen=True)
class RobustConfig:
    path: str
    members: int
    seed: int
    variables: tuple[Variable, ...]
    uncertainty: SweepConfig  # the common random members: distributions, base, solver
    objective: Objective
    constraints: tuple[Constraint, ...]
    max_iterations: int = 50
    validation_members: int = 0  # 0: 10 × members
    smoothing: float = 0.1
    kind: str = "robust"

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v.name for v in self.variables)

    def metrics(self) -> tuple[str, ...]:
        """The solver's metrics whose values and derivatives the study needs."""
        wanted = {self.objective.metric, *(c.metric for c in self.constraints)}
        if "overshoot" in wanted:
            wanted |= {"v_peak", "v_plateau"}
        # In table order: the same metrics are the same compiled solve, however asked.
        return tuple(m for m in metric_names(self.uncertainty.simulation) if m in wanted)


def _allowed_metrics(settings) -> tuple[str, ...]:
    return tuple(m for m in metric_names(settings) if m not in NOT_DIFFERENTIABLE) + DERIVED_METRICS


def _stat(path, key: str, value: Any) -> str:
    if value in ("mean", "sd", "mean+2sd"):
        return value
    match = _QUANTILE.match(str(value))
    if match and 1 <= int(match.group(1)) <= 99:
        return value
    raise ConfigError(path, key, f"unknown statistic {value!r}; one of {STATS_HELP}")


def _objective(path, table: Any, allowed) -> Objective:
    if not isinstance(table, dict):
        raise ConfigError(path, "design.objective", "is missing: give minimize = { metric, "
                          "stat } or target = { metric, stat, value }")  # fmt: skip
    check_keys(path, "design.objective.", table, ("minimize", "target"))
    if len(table) != 1:
        raise ConfigError(path, "design.objective", "needs exactly one of minimize, target")
    sense, spec = next(iter(table.items()))
    key = f"design.objective.{sense}"
    if not isinstance(spec, dict):
        raise ConfigError(path, key, "must be a table { metric, stat" +
                          (", value }" if sense == "target" else " }"))  # fmt: skip
    keys = ("metric", "stat", "value") if sense == "target" else ("metric", "stat")
    check_keys(path, f"{key}.", spec, keys)
    for k in keys:
        if k not in spec:
            raise ConfigError(path, f"{key}.{k}", "is missing")
    metric = choice(path, f"{key}.metric", spec["metric"], allowed)
    stat = _stat(path, f"{key}.stat", spec["stat"])
    value = number(path, f"{key}.value", spec["value"]) if sense == "target" else None
    if value == 0:
        raise ConfigError(path, f"{key}.value", "must not be 0 (the distance is relative)")
    return Objective(sense, metric, stat, value)


def _constraints(path, tables: Any, allowed) -> tuple[Constraint, ...]:
    if tables is None:
        return ()
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(path, "design.constraint", "must be [[design.constraint]] tables")
    out = []
    for i, table in enumerate(tables):
        key = f"design.constraint[{i}]"
        check_keys(path, f"{key}.", table, ("metric", "low", "high", "probability"))
        if "metric" not in table:
            raise ConfigError(path, f"{key}.metric", "is missing")
        metric = choice(path, f"{key}.metric", table["metric"], allowed)
        low = number(path, f"{key}.low", table["low"]) if "low" in table else None
        high = number(path, f"{key}.high", table["high"]) if "high" in table else None
        if low is None and high is None:
            raise ConfigError(path, key, "needs low, high or both")
        if low is not None and high is not None and not low < high:
            raise ConfigError(path, key, f"low must be below high, got {low:g}, {high:g}")
        if "probability" not in table:
            raise ConfigError(path, f"{key}.probability", "is missing")
        p = number(path, f"{key}.probability", table["probability"])
        if not 0 < p < 1:
            raise ConfigError(path, f"{key}.probability", f"must lie in (0, 1), got {p:g}")
        out.append(Constraint(metric, low, high, p))
    return tuple(out)


def _variables(path, table: Any, base: dict[str, float], uncertain) -> tuple[Variable, ...]:
    out = []
    none = "no design variable: add [design.vars.NAME] with low and high"
    for name, key, spec in parameter_tables(path, "design.vars", table, none):
        if name in uncertain:
            raise ConfigError(path, key, f"{name} is both a design variable and uncertain "
                              "([params]): it is one or the other")  # fmt: skip
        if not isinstance(spec, dict):
            raise ConfigError(path, key, "must be a table with low, high (and start)")
        check_keys(path, f"{key}.", spec, _VAR_KEYS)
        for bound in ("low", "high"):
            if bound not in spec:
                raise ConfigError(path, f"{key}.{bound}", "is missing")
        low, high = number(path, f"{key}.low", spec["low"]), number(path, f"{key}.high",
                                                                    spec["high"])  # fmt: skip
        if not low < high:
            raise ConfigError(path, key, f"low must be below high, got low = {low:g}, "
                              f"high = {high:g}")  # fmt: skip
        sign = SIGNS.get(name)
        if (sign == "positive" and low <= 0) or (sign == "non-negative" and low < 0):
            raise ConfigError(path, f"{key}.low", f"{name} must be {sign}, got low = {low:g}")
        if "start" in spec:
            start = number(path, f"{key}.start", spec["start"])
        elif low <= base[name] <= high:
            start = base[name]
        else:
            start = math.sqrt(low * high) if low > 0 else 0.5 * (low + high)
        if not low <= start <= high:
            raise ConfigError(path, f"{key}.start", f"{start:g} lies outside "
                              f"[{low:g}, {high:g}]")  # fmt: skip
        out.append(Variable(name, low, high, start))
    return tuple(out)


def load(path: Path, raw: dict[str, Any]) -> RobustConfig:
    """A `kind = "robust"` study; `ConfigError` names the file and key of a problem."""
    check_keys(path, "", raw, _TOP_KEYS)
    design = raw["design"]
    check_keys(path, "design.", design, _DESIGN_KEYS)
    members = number(path, "design.members", design.get("members", 1024), integer=True)
    if members < 16:
        raise ConfigError(path, "design.members", f"must be at least 16, got {members}")
    seed = number(path, "design.seed", design.get("seed", 0), integer=True)
    method = choice(path, "design.method", design.get("method", "sobol"), ("sobol", "random"))
    sweep_raw = {k: raw[k] for k in ("params", "correlation", "base", "simulation", "execution")
                 if k in raw}  # fmt: skip
    sweep_raw["sweep"] = {"method": method, "n": members, "seed": seed}
    uncertainty = parse_config(sweep_raw, path)
    allowed = _allowed_metrics(uncertainty.simulation)
    variables = _variables(path, design.get("vars"), uncertainty.base_values(),
                           uncertainty.varied)  # fmt: skip
    validation = number(path, "design.validation_members",
                        design.get("validation_members", 10 * members), integer=True)  # fmt: skip
    if validation < 16:
        raise ConfigError(path, "design.validation_members", "must be at least 16")
    smoothing = number(path, "design.smoothing", design.get("smoothing", 0.1))
    if not 0 < smoothing <= 1:
        raise ConfigError(path, "design.smoothing", f"must lie in (0, 1], got {smoothing:g}")
    iterations = number(path, "design.max_iterations", design.get("max_iterations", 50),
                        integer=True)  # fmt: skip
    if iterations < 1:
        raise ConfigError(path, "design.max_iterations", "must be at least 1")
    return RobustConfig(
        path=str(path), members=members, seed=seed, variables=variables,
        uncertainty=uncertainty, objective=_objective(path, design.get("objective"), allowed),
        constraints=_constraints(path, design.get("constraint"), allowed),
        max_iterations=iterations, validation_members=validation, smoothing=smoothing,
    )  # fmt: skip
