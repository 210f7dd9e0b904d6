"""Design under uncertainty: choose design variables (the throttle C, the volume V0, any
parameter) so that the cylinder meets its spec for the members it will really see.

Sample-average approximation: a fixed set of common random members (the `[params]`
distributions and `[correlation]` of a sweep, `members` of them) is solved at every
iterate as one batched sweep, with the forward-mode sensitivities of every member's
metrics to the design variables (the sweep engine's workers: the same compiled solve at
every iterate). Fixed members make the objective a deterministic, almost everywhere
smooth function of the design, which SciPy's SLSQP optimises on the design variables
scaled to [0, 1] (log-scaled where the bounds are positive), with exact gradients:

- statistics: the mean, the sd, mean + 2·sd, and quantiles by the Harrell-Davis estimator
  (a Beta-weighted sum of every order statistic: continuous in the design, with a
  gradient that barely jumps where two members swap ranks, where the sample quantile's
  jumps from one member to the next);
- a chance constraint P(low ≤ y ≤ high) ≥ p by a smoothed indicator: each member counts
  σ((y − low)/τ)·σ((high − y)/τ), σ the logistic function and τ = `smoothing` × the sd of
  y at the start: its gradient is nonzero where members are near the limits, where the
  exact indicator's is zero almost everywhere. A member without a value counts as outside.

After the optimiser stops, `validation_members` new members (another seed) are solved at
the chosen design: the objective and each constraint's probability out of sample, with
95 % intervals (`uq.summary`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from ...config_io import (
    ConfigError,
    check_keys,
    choice,
    number,
    parameter_tables,
)
from ...execution.session import SessionSpec
from ...model.names import SIGNS
from ...solver.columns import (
    DERIVED_METRICS,
    NOT_DIFFERENTIABLE,
    add_derived,
    derivative_name,
    metric_names,
)
from ...sweep import sampling
from ...sweep.config import SweepConfig, parse_config
from ...sweep.uncertainty import json_safe
from ...uq import summary as uq_summary
from .. import verdicts

_TOP_KEYS = ("design", "params", "correlation", "base", "simulation", "execution")
_DESIGN_KEYS = ("kind", "members", "seed", "method", "vars", "objective", "constraint",
                "max_iterations", "validation_members", "smoothing")  # fmt: skip
_VAR_KEYS = ("low", "high", "start")
_QUANTILE = re.compile(r"^p(\d\d)$")
STATS_HELP = "mean, sd, mean+2sd, or a quantile p01..p99"
UNDEFINED_OBJECTIVE = 1e6  # scaled objective where no member has the metric
# SLSQP's stop: the scaled objective's change between iterates (its first step moves it by
# ~FIRST_STEP²): a tail statistic of common members is not smoother than that, so tighter
# only adds iterations; a target's squared distance goes to 0, 1e-8 at a miss of 1e-4.
FTOL = {"minimize": 1e-7, "target": 1e-12}
# A constraint met to within this much probability is met: SLSQP's iterates sit on an
# active constraint to about 1e-8, on either side.
FEASIBILITY_TOLERANCE = 1e-6
FIRST_STEP = 0.1  # the first step's length in the scaled design box [0, 1]^k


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


# --- statistics and their gradients ----------------------------------------------------


def _harrell_davis_weights(n: int, p: float) -> np.ndarray:
    from scipy.special import betainc

    a, b = p * (n + 1), (1 - p) * (n + 1)
    edges = betainc(a, b, np.arange(n + 1) / n)
    return np.diff(edges)


def statistic(y: np.ndarray, g: np.ndarray, stat: str) -> tuple[float, np.ndarray]:
    """`stat` of the members' values y (n,) and its gradient from their gradients g (n, k),
    over the members with a value."""
    ok = np.isfinite(y) & np.isfinite(g).all(axis=1)
    y, g = y[ok], g[ok]
    if len(y) < 2:
        return math.nan, np.full(g.shape[1], np.nan)
    mean, dmean = float(y.mean()), g.mean(axis=0)
    if stat == "mean":
        return mean, dmean
    sd = float(y.std(ddof=1))
    dsd = ((y - mean)[:, None] * (g - dmean)).sum(axis=0) / ((len(y) - 1) * sd) if sd else 0 * dmean
    if stat == "sd":
        return sd, dsd
    if stat == "mean+2sd":
        return mean + 2 * sd, dmean + 2 * dsd
    order = np.argsort(y, kind="stable")
    w = _harrell_davis_weights(len(y), int(stat[1:]) / 100)
    return float(w @ y[order]), w @ g[order]


def _sigmoid(x):
    return 0.5 * (1 + np.tanh(0.5 * x))


def smooth_probability(y, g, low, high, tau) -> tuple[float, np.ndarray]:
    """The smoothed share of members inside [low, high] and its gradient; members without
    a value count as outside."""
    ok = np.isfinite(y) & np.isfinite(g).all(axis=1)
    inside = np.zeros_like(y)
    slope = np.zeros_like(y)
    yv = y[ok]
    a = _sigmoid((yv - low) / tau) if low is not None else np.ones_like(yv)
    b = _sigmoid((high - yv) / tau) if high is not None else np.ones_like(yv)
    da = a * (1 - a) / tau if low is not None else np.zeros_like(yv)
    db = -b * (1 - b) / tau if high is not None else np.zeros_like(yv)
    inside[ok], slope[ok] = a * b, da * b + a * db
    grad = (slope[:, None] * np.where(np.isfinite(g), g, 0.0)).sum(axis=0) / len(y)
    return float(inside.mean()), grad


# --- the batched solve -----------------------------------------------------------------


class Sample:
    """Members of the uncertain inputs, solved at any design with the derivatives of the
    study's metrics to the design variables, through a sweep executor kept open."""

    def __init__(self, config: RobustConfig, uncertainty: SweepConfig, executor, workers: int):
        self.config, self.executor, self.workers = config, executor, workers
        self.spec = spec_of(config, uncertainty)
        blocks = list(sampling.blocks(uncertainty))
        self.values = {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
        self.count = len(self.values["member"])
        self.solved = 0

    def solve(self, design: dict[str, float]) -> dict[str, np.ndarray]:
        """Every member's columns at `design` (metrics, `overshoot`, their derivatives, the
        status labels), in member order."""
        from ...sweep.engine import solve_members

        values = {**self.values, **{k: np.full(self.count, v) for k, v in design.items()}}
        columns = solve_members(self.executor, self.spec, values).columns
        self.solved += self.count
        return add_derived(columns, self.config.names)


def spec_of(config: RobustConfig, uncertainty: SweepConfig) -> SessionSpec:
    from ...sweep.engine import session_spec

    spec = session_spec(uncertainty)
    return dataclasses.replace(spec, sensitivity=(config.metrics(), config.names))


def _gradients(columns, metric: str, names) -> np.ndarray:
    return np.column_stack([columns[derivative_name(metric, p)] for p in names])


# --- the optimisation ------------------------------------------------------------------


class Problem:
    """The SAA objective and constraints on the scaled design x ∈ [0, 1]^k, with their
    exact gradients; one batched solve per new x (cached)."""

    def __init__(self, config: RobustConfig, sample: Sample):
        self.config, self.sample = config, sample
        self.cache: dict[tuple, dict] = {}
        self.scale: float | None = None
        self.taus: list[float] | None = None
        self.evaluations: list[dict] = []

    def design(self, x) -> dict[str, float]:
        x = np.clip(np.asarray(x, dtype=float), 0, 1)
        return {v.name: v.from_unit(float(xi))
                for v, xi in zip(self.config.variables, x, strict=True)}  # fmt: skip

    def evaluate(self, x) -> dict:
        key = tuple(np.round(np.asarray(x, dtype=float), 15))
        if key in self.cache:
            return self.cache[key]
        config = self.config
        design = self.design(x)
        columns = self.sample.solve(design)
        x = np.clip(np.asarray(x, dtype=float), 0, 1)
        chain = np.array([v.dvalue_dunit(float(xi))
                          for v, xi in zip(config.variables, x, strict=True)])  # fmt: skip
        obj = config.objective
        gradients = {m: _gradients(columns, m, config.names)
                     for m in {obj.metric, *(c.metric for c in config.constraints)}}  # fmt: skip
        value, grad = statistic(columns[obj.metric], gradients[obj.metric], obj.stat)
        if self.taus is None:  # τ from the spread at the start
            self.taus = [config.smoothing * max(float(np.nanstd(columns[c.metric])), 1e-300)
                         for c in config.constraints]  # fmt: skip
        probabilities = [smooth_probability(columns[c.metric], gradients[c.metric], c.low, c.high,
                                            tau)
                         for c, tau in zip(config.constraints, self.taus, strict=True)]  # fmt: skip
        exact = [uq_summary.probability(columns[c.metric], c.low, c.high)[
            "probability_missing_as_outside"] for c in config.constraints]
        if obj.sense == "target":
            f = ((value - obj.value) / obj.value) ** 2
            df = 2 * (value - obj.value) / obj.value**2 * grad * chain
        else:
            f, df = value, grad * chain
        if self.scale is None:
            # SLSQP's first step is the gradient itself (its Hessian estimate starts as the
            # identity): scaled so that it moves FIRST_STEP of the box, not to its corners,
            # where members run to the end of the stroke and lose their metrics.
            norm = float(np.linalg.norm(df))
            self.scale = norm / FIRST_STEP if math.isfinite(norm) and norm > 0 else 1.0
        f, df = f / self.scale, df / self.scale
        if not math.isfinite(f):  # no member has a value here: a wall the search backs off
            f, df = UNDEFINED_OBJECTIVE, np.zeros_like(grad)
        out = {
            "design": design, "statistic": value, "statistic_gradient": grad,
            "f": f, "df_dx": df,
            "probabilities": [p for p, _ in probabilities],
            "dp_dx": [dp * chain for _, dp in probabilities],
            "exact_probabilities": exact,
            "columns": columns,
            "without_value": int((~np.isfinite(columns[obj.metric])).sum()),
        }
        self.cache[key] = out
        self.evaluations.append(out)
        return out

    def feasible(self, out: dict) -> bool:
        return self.feasibility(out) >= -FEASIBILITY_TOLERANCE

    def feasibility(self, out: dict) -> float:
        """The worst margin of the smoothed constraints (≥ 0: all met)."""
        margins = [p - c.probability for p, c in zip(out["probabilities"],
                                                     self.config.constraints, strict=True)]
        return min(margins, default=0.0)


def optimise(problem: Problem) -> tuple[np.ndarray, list[dict], str]:
    """SLSQP from the start; returns (best x, the iterates, SciPy's message)."""
    from scipy.optimize import minimize

    config = problem.config
    x0 = np.array([v.to_unit(v.start) for v in config.variables])
    iterates: list[dict] = []

    def record(x):
        out = problem.evaluate(x)
        iterates.append(_iterate_entry(problem, out))

    record(x0)
    def margin(x, j):
        return problem.evaluate(x)["probabilities"][j] - config.constraints[j].probability

    constraints = [{"type": "ineq", "fun": margin, "args": (j,),
                    "jac": lambda x, j: problem.evaluate(x)["dp_dx"][j]}
                   for j in range(len(config.constraints))]  # fmt: skip
    result = minimize(lambda x: problem.evaluate(x)["f"], x0,
                      jac=lambda x: problem.evaluate(x)["df_dx"], method="SLSQP",
                      bounds=[(0.0, 1.0)] * len(x0), constraints=constraints, callback=record,
                      options={"maxiter": config.max_iterations,
                               "ftol": FTOL[config.objective.sense]})  # fmt: skip
    # The best iterate seen: feasible first (smoothed constraints), then the objective.
    candidates = list(problem.cache.items())
    feasible = [(k, o) for k, o in candidates if problem.feasible(o)]
    pool = feasible or candidates
    key = min(pool, key=lambda ko: ko[1]["f"] if feasible else -problem.feasibility(ko[1]))[0]
    best = np.array(key)
    if not np.allclose(best, result.x):
        record(best)
    return best, iterates, str(result.message)


def _iterate_entry(problem: Problem, out: dict) -> dict:
    return {"design": out["design"], "objective": out["statistic"],
            "constraints": [{"metric": c.metric, "probability_smoothed": p,
                             "probability": e}
                            for c, p, e in zip(problem.config.constraints,
                                               out["probabilities"], out["exact_probabilities"],
                                               strict=True)]}  # fmt: skip


# --- validation, outputs ---------------------------------------------------------------


def estimate(values: np.ndarray, stat: str, seed: int) -> dict:
    """{"value", "interval"}: `stat` of the finite values with its 95 % interval (order
    statistics for quantiles, the bootstrap for the moments)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if stat.startswith("p") and stat[1:].isdigit():
        return uq_summary.quantile(x, int(stat[1:]) / 100)
    if len(x) < 2:
        return {"value": math.nan, "interval": [math.nan, math.nan]}
    means, sds = uq_summary.bootstrap_moments(x[:, None], seed)
    replicates = {"mean": means, "sd": sds, "mean+2sd": means + 2 * sds}[stat][:, 0]
    value = {"mean": x.mean(), "sd": x.std(ddof=1),
             "mean+2sd": x.mean() + 2 * x.std(ddof=1)}[stat]  # fmt: skip
    lo, hi = np.nanpercentile(replicates, [2.5, 97.5])
    return {"value": float(value), "interval": [float(lo), float(hi)]}


def members_needed(inside: float, target: float, members: int) -> int:
    """Common members for which the 95 % half-width of the in-sample probability is below
    half its margin over the target (at least twice as many as now), a power of 2."""
    margin = max(inside - target, 0.0025)
    need = 1.96**2 * max(inside * (1 - inside), target * (1 - target)) / (margin / 2) ** 2
    return 1 << max(int(math.ceil(need)), 2 * members).bit_length()


def run(config: RobustConfig, out_dir: str | Path) -> dict[str, Any]:
    """Optimise, validate, and write DIR/design.json and DIR/report/; return the result."""
    from ...sweep.engine import make_executor

    started = time.perf_counter()
    workers = config.uncertainty.execution.workers
    executor = make_executor(workers, spec=spec_of(config, config.uncertainty))
    try:
        sample = Sample(config, config.uncertainty, executor, workers)
        problem = Problem(config, sample)
        best_x, iterates, message = optimise(problem)
        best = problem.evaluate(best_x)
        validation_config = dataclasses.replace(config.uncertainty, n=config.validation_members,
                                                seed=config.seed + 1)  # fmt: skip
        validation = Sample(config, validation_config, executor, workers)
        held_out = validation.solve(best["design"])
    except BaseException:  # Ctrl-C or a failure: the workers are stopped, not waited for
        executor.terminate()
        raise
    finally:
        executor.close()
    result = _result(config, problem, best, iterates, message, held_out,
                     sample.solved + validation.solved, time.perf_counter() - started)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "design.json").write_text(json.dumps(json_safe(result), indent=2) + "\n")
    _report(config, result, problem.evaluations[0]["columns"], held_out, out / "report")
    return result


def _result(config, problem, best, iterates, message, held_out, solved, seconds) -> dict:
    obj = config.objective
    names = config.names
    validation_constraints = []
    for c in config.constraints:
        p = uq_summary.probability(held_out[c.metric], c.low, c.high)
        validation_constraints.append({
            "metric": c.metric, "target": c.probability,
            "probability": p["probability_missing_as_outside"],
            "interval": p["interval_missing_as_outside"],
            "without_value": int((~np.isfinite(held_out[c.metric])).sum()),
            "verdict": verdicts.chance(p["probability_missing_as_outside"],
                                       p["interval_missing_as_outside"], c.probability),
        })  # fmt: skip
    met_in_sample = problem.feasible(best)
    met_out = all(v["verdict"] != verdicts.NOT_MET for v in validation_constraints)
    if not met_in_sample:
        status = "infeasible"
        note = ("no design within the bounds meets every constraint on the common members: "
                "the best found is the one closest to meeting them")  # fmt: skip
    elif not met_out:
        status = "constraint_not_met_out_of_sample"
        worst = min(range(len(config.constraints)),
                    key=lambda j: validation_constraints[j]["probability"]
                    - config.constraints[j].probability)  # fmt: skip
        c = config.constraints[worst]
        suggested = members_needed(best["exact_probabilities"][worst], c.probability,
                                   config.members)  # fmt: skip
        note = (f"P({c.metric} in spec) out of sample is "
                f"{validation_constraints[worst]['probability']:.3f} < {c.probability:g}: the "
                f"common members overstate it; try members = {suggested}")  # fmt: skip
    elif uncertain := [v for v in validation_constraints
                       if v["verdict"] == verdicts.MET_IN_ESTIMATE]:  # fmt: skip
        status = "met_in_estimate"
        note = "; ".join(f"P({v['metric']} in spec) out of sample is {v['probability']:.3f} "
                         f"[{v['interval'][0]:.3f}, {v['interval'][1]:.3f}] ≥ {v['target']:g}: "
                         f"{verdicts.MET_IN_ESTIMATE}" for v in uncertain)  # fmt: skip
    else:
        status = "ok"
        note = ("every constraint is met out of sample, with 95 % confidence"
                if config.constraints else "no constraint to meet")  # fmt: skip
    grad = best["statistic_gradient"]
    flags = verdicts.at_bounds(best["design"], {v.name: (v.low, v.high) for v in config.variables},
                               dict(zip(names, _objective_gradient(config, best), strict=True)),
                               objective=_objective_text(obj))  # fmt: skip
    if flags:
        note += "; " + verdicts.bounds_note(flags)
    return {
        "kind": "robust",
        "status": status,
        "note": note,
        "at_bounds": flags,
        "design": best["design"],
        "fitted": best["design"],
        "objective": {"sense": obj.sense, "metric": obj.metric, "stat": obj.stat,
                      "target": obj.value, "value": best["statistic"]},  # fmt: skip
        "constraints": [{"metric": c.metric, "low": c.low, "high": c.high,
                         "target": c.probability, "probability": e,
                         "probability_smoothed": p}
                        for c, e, p in zip(config.constraints, best["exact_probabilities"],
                                           best["probabilities"], strict=True)],  # fmt: skip
        "validation": {"members": config.validation_members, "seed": config.seed + 1,
                       "objective": estimate(held_out[obj.metric], obj.stat, config.seed),
                       "constraints": validation_constraints},  # fmt: skip
        "sensitivities": {name: {"d_statistic": float(g), "elasticity": _elasticity(
            g, best["design"][name], best["statistic"])}
            for name, g in zip(names, grad, strict=True)},  # fmt: skip
        "iterations": iterates,
        "evaluations": len(problem.evaluations),
        "members": config.members,
        "members_solved": solved,
        "optimizer": message,
        "wall_seconds": seconds,
    }


def _objective_text(obj: Objective) -> str:
    if obj.sense == "target":
        return f"the distance of the {obj.stat} of {obj.metric} to {obj.value:g}"
    return f"the {obj.stat} of {obj.metric}"


def _objective_gradient(config: RobustConfig, best: dict) -> np.ndarray:
    """d(objective)/d(variable) in the variables' units: the statistic's gradient, or, for
    a target, that of the squared relative distance to it (what SLSQP minimises)."""
    obj, grad = config.objective, np.asarray(best["statistic_gradient"], dtype=float)
    if obj.sense == "target":
        return 2 * (best["statistic"] - obj.value) / obj.value**2 * grad
    return grad


def _elasticity(gradient: float, value: float, statistic: float) -> float | None:
    return float(gradient * value / statistic) if statistic else None


def _report(config: RobustConfig, result: dict, start: dict, design: dict, out: Path) -> None:
    from ... import plots
    from ...model.names import label, unit_for_people

    def quantity(name: str, value) -> str:  # '0.0003 m^3', '3 bar': in the unit people read
        if value is None:
            return "–"
        shown, factor = unit_for_people(name)
        return f"{value * factor:.5g} {shown}".rstrip(" -")

    out.mkdir(parents=True, exist_ok=True)
    obj, val = result["objective"], result["validation"]
    plots.design_convergence(result["iterations"], [c.probability for c in config.constraints],
                             out / "convergence.png",
                             objective=f"{obj['stat']} of {label(obj['metric'])}",
                             factor=unit_for_people(obj["metric"])[1])  # fmt: skip
    lines = [f"# Robust design: {config.path}", "",
             f"Status: **{result['status']}**: {result['note']}.", ""]  # fmt: skip
    lines += [f"- **{flag['text']}**" for flag in result.get("at_bounds", ())]
    lines += ([""] if result.get("at_bounds") else []) + [
        "| design variable | unit | start | design | bounds |", "|---|---|---|---|---|"]
    for v in config.variables:
        shown, factor = unit_for_people(v.name)
        lines.append(f"| {v.name} | {shown} | {v.start * factor:.5g} | "
                     f"{result['design'][v.name] * factor:.5g} | "
                     f"[{v.low * factor:.4g}, {v.high * factor:.4g}] |")  # fmt: skip
    lo, hi = val["objective"]["interval"]
    lines += ["", f"Objective: {obj['sense']} the {obj['stat']} of {label(obj['metric'])}"
              + (f" (target {quantity(obj['metric'], obj['target'])})"
                 if obj["target"] is not None else "")
              + f": {quantity(obj['metric'], obj['value'])} on the {config.members} common "
              f"members; {quantity(obj['metric'], val['objective']['value'])} "
              f"[{quantity(obj['metric'], lo)}, {quantity(obj['metric'], hi)}] on "
              f"{val['members']} new members (95 % interval).", "",
              "| constraint | target | in sample | out of sample (95 % interval) | verdict |",
              "|---|---|---|---|---|"]  # fmt: skip
    for c, v in zip(result["constraints"], val["constraints"], strict=True):
        band = " and ".join(f"{s} {quantity(c['metric'], b)}"
                            for s, b in (("≥", c["low"]), ("≤", c["high"]))
                            if b is not None)  # fmt: skip
        lo, hi = v["interval"]
        lines.append(f"| P({c['metric']} {band}) | {c['target']:g} | {c['probability']:.4f} | "
                     f"{v['probability']:.4f} [{lo:.4f}, {hi:.4f}] | {v['verdict']} |")  # fmt: skip
    lines += ["", "Probabilities are fractions of the members [-]; a constraint is met with "
              "confidence where its whole interval clears the target.", "",
              "![convergence](convergence.png)", ""]  # fmt: skip
    shown = dict.fromkeys([obj["metric"], *(c.metric for c in config.constraints)])
    for metric in shown:
        limits = [(c.low, c.high) for c in config.constraints if c.metric == metric]
        low, high = limits[0] if limits else (None, None)
        png = plots.before_after(start[metric], design[metric],
                                 out / f"before_after_{metric}.png", metric=metric, low=low,
                                 high=high)  # fmt: skip
        lines += [f"![{metric}]({png.name})", ""]
    lines += ["Sensitivity of the objective's statistic to each design variable at the design "
              "(exact, through the solver):", "", "| variable | d statistic / d variable | "
              "unit | elasticity [-] |", "|---|---|---|---|"]  # fmt: skip
    for name, s in result["sensitivities"].items():
        e = "–" if s["elasticity"] is None else f"{s['elasticity']:.4g}"
        per, factor = unit_for_people(derivative_name(obj["metric"], name))
        lines.append(f"| {name} | {s['d_statistic'] * factor:.4g} | {per} | {e} |")
    lines += ["", f"{result['members_solved']} members solved in {result['evaluations']} "
              f"evaluations, {result['wall_seconds']:.1f} s."]  # fmt: skip
    (out / "report.md").write_text("\n".join(lines) + "\n")
