"""Bayesian calibration: the posterior of model parameters given measurements, by NUTS
through the solver.

- Priors per `[design.infer.NAME]` with the distribution keys of a sweep's `[params]`
  (checked by `uq.distributions`); their log-densities are written here in JAX, since
  `uq` is NumPy only.
- The sampler moves in an unconstrained space: θ = exp(u) for a lognormal prior (and
  exp of a logistic map for a log-uniform one), θ = low + (high − low)·σ(u) for a prior
  on [low, high] (truncnormal, triangular, uniform), θ = u for a normal one; the density
  carries the map's log-Jacobian. An inferred noise sd is exp(v) with a half-normal prior.
- Each log-density evaluation solves every measurement condition as one vmapped batch;
  its gradient is forward-mode autodiff through that solve (one tangent per inferred
  model parameter: a handful, so cheaper than the reverse-mode adjoint), handed to the
  sampler's `jax.grad` as a custom VJP. The chains are vmapped together. Gate times
  alone are solved by `solver/gate_loop.py` (only what they need, up to the last gate),
  anything else by the sweeps' `member_metrics`.
- NUTS and Stan's window adaptation from BlackJAX (per chain); R-hat and bulk/tail ESS
  from ArviZ.

Output in DIR: `design.json`, `posterior.nc` (ArviZ InferenceData: posterior,
sample_stats, observed_data) and `report/` (report.md, trace.png, pair.png,
predictive.png).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ..config_io import (
    ConfigError,
    check_keys,
    choice,
    number,
    parse_base,
    parse_simulation,
    readable,
)
from ..model.names import ALL_NAMES, DEFAULTS, SIGNS, physical_problems, suggest
from ..solver.columns import NOT_DIFFERENTIABLE, metric_names
from ..solver.settings import SolverSettings
from ..uq import distributions as dists

# The paper's Tables 2-4 (five runs each) at the gate pairs `sweeps/calibrate_paper.toml`
# assumes (docs/model.md says why): the times the calibration fits.
PAPER_GATES = ((0.050, 0.110), (0.070, 0.130), (0.120, 0.180))
PAPER_TIMES = (
    (1.040, 1.125, 1.070, 1.062, 1.088),  # Table 2, beginning of the stroke
    (0.982, 0.963, 0.975, 0.946, 0.955),  # Table 3, middle
    (0.960, 0.952, 0.966, 0.986, 0.967),  # Table 4, end
)
TRAJECTORY_COLUMNS = ("x", "v")
R_HAT_LIMIT = 1.01
PREDICTIVE_DRAWS = 100  # posterior draws the predictive bands are solved for
_DESIGN_KEYS = ("kind", "data", "chains", "warmup", "draws", "seed", "target_accept",
                "max_tree_depth", "workers", "infer", "noise")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Prior:
    """The prior of one inferred parameter: `dist` with its keys (`uq.distributions`)."""

    name: str
    dist: str
    values: dict[str, float]
    scale: str = "linear"

    def marginal(self) -> dists.Marginal:
        return dists.make(self.dist, self.values, self.scale)

    @property
    def transform(self) -> str:
        """How θ is reached from the sampler's u: "identity", "log", "logit" (onto
        [low, high]) or "logit_log" (onto [log low, log high], then exp)."""
        if self.dist == "normal":
            return "identity"
        if self.dist == "lognormal":
            return "log"
        if self.dist == "uniform" and self.scale == "log":
            return "logit_log"
        return "logit"


@dataclasses.dataclass(frozen=True)
class Observations:
    """Every measured value, flat: its column, its condition, its value (and time, for a
    trajectory sample; NaN otherwise). `conditions` holds the parameters that vary
    between conditions, one value per condition."""

    columns: tuple[str, ...]
    column: np.ndarray  # int, per observation: index into `columns`
    condition: np.ndarray  # int, per observation
    value: np.ndarray
    time: np.ndarray
    conditions: dict[str, np.ndarray]
    n_conditions: int


@dataclasses.dataclass(frozen=True)
class BayesConfig:
    path: str
    kind: str
    data_source: str
    priors: tuple[Prior, ...]
    noise: dict[str, tuple[str, float]]  # column → ("sd", value) or ("sd_prior", scale)
    observations: Observations
    base: dict[str, float]
    simulation: SolverSettings
    chains: int = 4
    warmup: int = 500
    draws: int = 1000
    seed: int = 0
    target_accept: float = 0.8
    max_tree_depth: int = 10
    workers: int | None = None  # processes for the chains; None: one per core (bayes_chains)
    # column → the name of the noise it shares with other columns (`group`); a column not
    # named here has a noise of its own, named after it.
    noise_groups: dict[str, str] = dataclasses.field(default_factory=dict)

    @property
    def inferred(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.priors)

    @property
    def noise_inferred(self) -> tuple[str, ...]:
        """The inferred noise sds, by name: one per group of columns sharing it (a column
        alone is a group named after it), in the order of their first column."""
        names = [self.noise_group(c) for c in self.observations.columns
                 if self.noise[c][0] == "sd_prior"]  # fmt: skip
        return tuple(dict.fromkeys(names))

    def noise_group(self, column: str) -> str:
        return self.noise_groups.get(column, column)

    def noise_columns(self, group: str) -> tuple[str, ...]:
        """The observed columns whose noise is `group`'s."""
        return tuple(c for c in self.observations.columns if self.noise_group(c) == group)

    def noise_scale(self, group: str) -> float:
        """The half-normal prior's scale of an inferred noise (its columns all give it)."""
        return self.noise[self.noise_columns(group)[0]][1]

    @property
    def names(self) -> tuple[str, ...]:
        """The sampled quantities: the inferred parameters, then `sd_<name>` per inferred
        noise (its column's name, or its group's)."""
        return self.inferred + tuple(f"sd_{c}" for c in self.noise_inferred)


# ----------------------------------------------------------------------------- config


def load(path: Path, raw: dict[str, Any]) -> BayesConfig:
    """Read and check a `kind = "bayes"` design config; `ConfigError` on bad input."""
    check_keys(path, "", raw, ("design", "base", "simulation"))
    design = raw["design"]
    check_keys(path, "design.", design, _DESIGN_KEYS)
    base = parse_base(path, raw)
    simulation = raw.get("simulation", {})
    if not isinstance(simulation, dict):
        raise ConfigError(path, "simulation", "must be a table")
    settings = parse_simulation(path, simulation)

    counts = {}
    for key, default, low in (("chains", 4, 1), ("warmup", 500, 10), ("draws", 1000, 10),
                              ("max_tree_depth", 10, 1)):  # fmt: skip
        counts[key] = number(path, f"design.{key}", design.get(key, default), integer=True)
        if counts[key] < low:
            raise ConfigError(path, f"design.{key}", f"must be at least {low}, got "
                              f"{counts[key]}")  # fmt: skip
    seed = number(path, "design.seed", design.get("seed", 0), integer=True)
    workers = design.get("workers")
    if workers is not None:
        workers = number(path, "design.workers", workers, integer=True)
        if workers < 0:
            raise ConfigError(path, "design.workers", f"must be 0 (this process) or a "
                              f"number of processes, got {workers}")  # fmt: skip
    target_accept = number(path, "design.target_accept", design.get("target_accept", 0.8))
    if not 0 < target_accept < 1:
        raise ConfigError(path, "design.target_accept", f"must lie in (0, 1), got "
                          f"{target_accept:g}")  # fmt: skip

    priors = _priors(path, design.get("infer"), base)
    data = design.get("data", "paper")
    if not isinstance(data, str):
        raise ConfigError(path, "design.data", f'must be "paper" or a CSV file, got {data!r}')
    if data == "paper":
        if "gates" not in simulation:
            settings = dataclasses.replace(settings, gates=PAPER_GATES)
        if len(settings.gates) != len(PAPER_TIMES):
            pairs = len(settings.gates)
            raise ConfigError(path, "simulation.gates", f"the paper's data are times at "
                              f"{len(PAPER_TIMES)} gate pairs, got {pairs}")  # fmt: skip
        observations = _paper_observations()
    else:
        observations = _csv_observations(path, data, settings, priors)
    if any(c in TRAJECTORY_COLUMNS for c in observations.columns) and settings.n_save < 2:
        raise ConfigError(path, "simulation.n_save", "a measured trajectory is compared "
                          "with the model's samples: set n_save (e.g. 2001)")  # fmt: skip
    noise, noise_groups = _noise(path, design.get("noise"), observations.columns)
    # The conditions with the base, every prior's median: a physical member each.
    members = {**DEFAULTS, **base}
    members.update({p.name: float(p.marginal().ppf(0.5)) for p in priors})
    members.update(observations.conditions)
    problems = physical_problems(members)
    if problems:
        key = "design.data" if observations.conditions else "design.infer"
        raise ConfigError(path, key, f"the prior medians with the data's conditions: "
                          f"{problems[0]}")  # fmt: skip
    return BayesConfig(
        path=str(path), kind="bayes", data_source=data, priors=priors, noise=noise,
        observations=observations, base=base, simulation=settings, seed=seed,
        target_accept=target_accept, workers=workers, noise_groups=noise_groups, **counts,
    )  # fmt: skip


def _priors(path, table: Any, base: dict[str, float]) -> tuple[Prior, ...]:
    if not isinstance(table, dict) or not table:
        raise ConfigError(path, "design.infer", "needs a prior per inferred parameter: "
                          "[design.infer.NAME] with dist and its keys")  # fmt: skip
    priors = []
    for name, spec in table.items():
        key = f"design.infer.{name}"
        if name not in ALL_NAMES:
            raise ConfigError(path, key, f"unknown parameter{suggest(name)}")
        if name in base:
            raise ConfigError(path, f"base.{name}", "is inferred: its prior replaces a base "
                              "value")  # fmt: skip
        if not isinstance(spec, dict) or "dist" not in spec:
            raise ConfigError(path, key, f"must be a table with dist (one of "
                              f"{', '.join(dists.NAMES)}) and its keys")  # fmt: skip
        dist = choice(path, f"{key}.dist", spec["dist"], dists.NAMES)
        needed = dists.KEYS[dist]
        allowed = needed + dists.OPTIONAL_KEYS.get(dist, ())
        for k in spec:
            if k != "dist" and k not in allowed:
                raise ConfigError(path, f"{key}.{k}", f"is not a key of dist = '{dist}' "
                                  f"(its keys: {', '.join(allowed)})")  # fmt: skip
        for k in needed:
            if k not in spec:
                raise ConfigError(path, f"{key}.{k}", f"is missing (dist = '{dist}' takes "
                                  f"{', '.join(needed)})")  # fmt: skip
        scale = spec.get("scale", "linear")
        if scale not in ("linear", "log"):
            raise ConfigError(path, f"{key}.scale", f"must be linear or log, got {scale!r}")
        prior = Prior(name, dist, {k: number(path, f"{key}.{k}", spec[k]) for k in needed},
                      scale)  # fmt: skip
        try:
            marginal = prior.marginal()
        except dists.DistributionError as exc:
            raise ConfigError(path, f"{key}.{exc.key}" if exc.key else key, str(exc)) from None
        mass = 0.0 if SIGNS.get(name) is None else dists.mass_below(marginal, 0.0)
        if mass > dists.NONPHYSICAL_TOLERANCE:
            raise ConfigError(path, key, f"puts a probability of {mass:.3g} on {name} ≤ 0, "
                              f"but {name} must be {SIGNS[name]}; use dist = 'lognormal' "
                              "or 'truncnormal' with low = 0 or above")  # fmt: skip
        priors.append(prior)
    return tuple(priors)


def _noise(path, table: Any, columns: tuple[str, ...]):
    """(column → (kind, value), column → group name for the columns given a `group`)."""
    table = {} if table is None else table
    if not isinstance(table, dict):
        raise ConfigError(path, "design.noise", "must be a table: COLUMN = { sd = ... } or "
                          "{ sd_prior = ... }")  # fmt: skip
    noise, groups = {}, {}
    for column, spec in table.items():
        key = f"design.noise.{column}"
        if column not in columns:
            raise ConfigError(path, key, f"is not an observed column of the data (those: "
                              f"{', '.join(columns)})")  # fmt: skip
        kinds = {"sd", "sd_prior"} & set(spec) if isinstance(spec, dict) else set()
        if len(kinds) != 1 or set(spec) - {"sd", "sd_prior", "group"}:
            raise ConfigError(path, key, "must be { sd = VALUE } (fixed) or "
                              "{ sd_prior = SCALE } (half-normal, inferred), with an optional "
                              'group = "NAME" (columns of one group share the noise)')  # fmt: skip
        (kind,) = kinds
        value = number(path, f"{key}.{kind}", spec[kind])
        if not value > 0:
            raise ConfigError(path, f"{key}.{kind}", f"must be positive, got {value:g}")
        noise[column] = (kind, value)
        if "group" in spec:
            if not isinstance(spec["group"], str) or not spec["group"].isidentifier():
                raise ConfigError(path, f"{key}.group", f"must be a name (letters, digits, "
                                  f"_), got {spec['group']!r}")  # fmt: skip
            groups[column] = spec["group"]
    for column in columns:
        if column not in noise:
            raise ConfigError(path, f"design.noise.{column}", "is missing: every observed "
                              "column needs one, { sd = ... } or { sd_prior = ... }")  # fmt: skip
    # One noise per group (a group may be named after a column: that column is in it too):
    # its columns must say the same of it.
    for column in columns:
        group = groups.get(column, column)
        first = next(c for c in columns if groups.get(c, c) == group)
        if noise[column] != noise[first]:
            message = f"shares the noise {group!r} with {first}: give both the same sd"
            raise ConfigError(path, f"design.noise.{column}", message + " or sd_prior")
    return noise, groups


def _paper_observations() -> Observations:
    columns = tuple(f"t_gate{i}" for i in range(len(PAPER_TIMES)))
    column = np.concatenate([np.full(len(t), i) for i, t in enumerate(PAPER_TIMES)])
    value = np.concatenate([np.asarray(t, dtype=float) for t in PAPER_TIMES])
    return Observations(columns, column, np.zeros(len(value), dtype=int), value,
                        np.full(len(value), np.nan), {}, 1)  # fmt: skip


def _csv_observations(path, data: str, settings: SolverSettings, priors) -> Observations:
    import pandas as pd

    file = (Path(path).parent / data).resolve()
    key = "design.data"
    readable(path, key, file)
    try:
        table = pd.read_csv(file)
    except FileNotFoundError:
        raise ConfigError(path, key, f"{file}: file not found") from None
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ConfigError(path, key, f"{file}: not a readable CSV ({exc})") from None
    if table.empty:
        raise ConfigError(path, key, f"{file}: no rows")
    metrics = tuple(m for m in metric_names(settings) if m not in NOT_DIFFERENTIABLE)
    inferred = {p.name for p in priors}
    conditions, observed = [], []
    for column in table.columns:
        if column in inferred:
            raise ConfigError(path, key, f"{file}: column '{column}' is an inferred "
                              "parameter, not a condition")  # fmt: skip
        if column in ALL_NAMES:
            conditions.append(column)
        elif column in metrics or column in TRAJECTORY_COLUMNS:
            observed.append(column)
        elif column != "t":
            hint = suggest(column, ALL_NAMES + metrics + TRAJECTORY_COLUMNS + ("t",))
            raise ConfigError(path, key, f"{file}: unknown column '{column}'{hint}; columns "
                              "are parameters (conditions), metrics of the gates in "
                              "[simulation] (observed), or t with x or v")  # fmt: skip
    trajectory = [c for c in observed if c in TRAJECTORY_COLUMNS]
    if "t" in table.columns and not trajectory:
        raise ConfigError(path, key, f"{file}: a column t needs a column x or v (the "
                          "measured trajectory)")  # fmt: skip
    if trajectory and "t" not in table.columns:
        raise ConfigError(path, key, f"{file}: column {trajectory[0]} needs a column t "
                          "(the sample times)")  # fmt: skip
    if trajectory and len(trajectory) != len(observed):
        raise ConfigError(path, key, f"{file}: a trajectory file (t with x or v) takes no "
                          "metric columns; give those in a file of their own")  # fmt: skip
    if not observed:
        raise ConfigError(path, key, f"{file}: no observed column (a metric such as "
                          "t_gate0 or v_plateau, or t with x or v)")  # fmt: skip
    numeric = {}
    for column in conditions + observed + (["t"] if trajectory else []):
        values = pd.to_numeric(table[column], errors="coerce").to_numpy(dtype=float)
        # An empty cell of an observed column is a value not measured in that row; a
        # condition or a time must be there.
        must = column in conditions or column == "t"
        bad = ~np.isfinite(values) if must else (~np.isfinite(values) & table[column].notna())
        if bad.any():
            raise ConfigError(path, key, f"{file}: column '{column}', row "
                              f"{int(np.flatnonzero(bad)[0]) + 2}: not a number")  # fmt: skip
        numeric[column] = values
    if trajectory:
        t = numeric["t"]
        if (t < 0).any() or (t > settings.t1).any():
            raise ConfigError(path, key, f"{file}: times t must lie in [0, t1 = "
                              f"{settings.t1:g}]")  # fmt: skip
    rows = (
        np.stack([numeric[c] for c in conditions], axis=1)
        if conditions
        else np.zeros((len(table), 0))
    )
    unique, condition_of_row = np.unique(rows, axis=0, return_inverse=True)
    columns = tuple(observed)
    column, condition, value, times = [], [], [], []
    for i, name in enumerate(columns):
        keep = np.isfinite(numeric[name])
        column.append(np.full(keep.sum(), i))
        condition.append(condition_of_row.ravel()[keep])
        value.append(numeric[name][keep])
        times.append(numeric["t"][keep] if trajectory else np.full(keep.sum(), np.nan))
    if not sum(len(v) for v in value):
        raise ConfigError(path, key, f"{file}: no measured value")
    return Observations(
        columns, np.concatenate(column), np.concatenate(condition), np.concatenate(value),
        np.concatenate(times), {c: unique[:, j] for j, c in enumerate(conditions)},
        len(unique),
    )  # fmt: skip


# ------------------------------------------------------------------ the log-density


def _prior_bounds(prior: Prior) -> tuple[float, float]:
    v = prior.values
    if prior.transform == "logit_log":
        return math.log(v["low"]), math.log(v["high"])
    return v.get("low", -math.inf), v.get("high", math.inf)


def to_theta(prior: Prior, u):
    """θ from the sampler's unconstrained u (NumPy or JAX)."""
    import jax.numpy as jnp

    kind = prior.transform
    if kind == "identity":
        return u
    if kind == "log":
        return jnp.exp(u)
    low, high = _prior_bounds(prior)
    inside = low + (high - low) * _sigmoid(u)
    return jnp.exp(inside) if kind == "logit_log" else inside


def to_u(prior: Prior, theta: np.ndarray) -> np.ndarray:
    kind = prior.transform
    theta = np.asarray(theta, dtype=float)
    if kind == "identity":
        return theta
    if kind == "log":
        return np.log(theta)
    low, high = _prior_bounds(prior)
    s = ((np.log(theta) if kind == "logit_log" else theta) - low) / (high - low)
    return np.log(s) - np.log1p(-s)


def _sigmoid(u):
    import jax

    return jax.nn.sigmoid(u)


def log_prior_u(prior: Prior, u):
    """log p(θ(u)) + log |dθ/du|: the prior's density in the sampler's space (JAX)."""
    import jax
    import jax.numpy as jnp

    v = prior.values
    if prior.dist == "lognormal":  # θ = exp(u): u is normal
        return _normal_logpdf(u, math.log(v["median"]), v["sigma"])
    if prior.dist == "normal":
        return _normal_logpdf(u, v["mean"], v["sd"])
    # The logistic map's log-Jacobian: log(high − low) + log σ(u) + log(1 − σ(u)).
    low, high = _prior_bounds(prior)
    log_jacobian = math.log(high - low) + jax.nn.log_sigmoid(u) + jax.nn.log_sigmoid(-u)
    if prior.dist == "uniform":
        # Uniform in θ (or in log θ for "logit_log"): a density 1/(high − low) there.
        return log_jacobian - math.log(high - low)
    theta = to_theta(prior, u)
    if prior.dist == "truncnormal":
        return (
            _normal_logpdf(theta, v["mean"], v["sd"])
            - math.log(_truncation_mass(prior))
            + log_jacobian
        )
    # Triangular: piecewise linear on [low, high], peak at mode.
    a, c, b = v["low"], v["mode"], v["high"]
    left = jnp.log(jnp.maximum(2 * (theta - a), 1e-300)) - math.log((b - a) * max(c - a, 1e-300))
    right = jnp.log(jnp.maximum(2 * (b - theta), 1e-300)) - math.log((b - a) * max(b - c, 1e-300))
    return jnp.where(theta <= c, left, right) + log_jacobian


def _truncation_mass(prior: Prior) -> float:
    """The normal's probability of [low, high], in the tail where its digits are kept."""
    from scipy.special import ndtr

    v = prior.values
    a, b = (v["low"] - v["mean"]) / v["sd"], (v["high"] - v["mean"]) / v["sd"]
    if a > 0:  # mirrored: a band far above the mean would round to 1 - 1
        a, b = -b, -a
    return float(ndtr(b) - ndtr(a))


def _normal_logpdf(x, mean, sd):
    return -0.5 * ((x - mean) / sd) ** 2 - math.log(sd) - 0.5 * math.log(2 * math.pi)


def log_halfnormal_v(v, scale: float):
    """A half-normal(scale) prior on σ = exp(v), with its log-Jacobian v."""
    import jax.numpy as jnp

    sigma = jnp.exp(v)
    return math.log(2.0) + _normal_logpdf(sigma, 0.0, scale) + v


def _settings(config: BayesConfig) -> SolverSettings:
    return dataclasses.replace(config.simulation, adjoint="forward")


def predictor(config: BayesConfig, *, general: bool = False):
    """θ (the inferred model parameters, in `config.inferred` order) → the model's value
    of every observation, from one vmapped solve of all the conditions (JAX).

    `general`: solve by `member_metrics` even where the gate loop would serve (to compare
    the two, `benchmarks/gate_loop.py`)."""
    import jax
    import jax.numpy as jnp

    from ..model.params import Params
    from ..solver import gate_loop
    from ..solver.member import simulate_traced

    obs = config.observations
    settings = _settings(config)
    structure, numbers = settings.structure(), settings.numbers()
    base = Params.from_mapping(config.base)
    names = config.inferred
    conditions = {k: jnp.asarray(v) for k, v in obs.conditions.items()}
    trajectory = any(c in TRAJECTORY_COLUMNS for c in obs.columns)
    column, condition = np.asarray(obs.column), np.asarray(obs.condition)
    times = jnp.asarray(np.nan_to_num(obs.time))

    # Gate times alone (the paper's data): a loop that computes only those, and stops at
    # the last gate; anything else: the general solve.
    gates_only = not (trajectory or general) and gate_loop.supports(structure, obs.columns)

    def solve_condition(theta, condition_values):
        member = base.replace(**condition_values, **{n: theta[i] for i, n in enumerate(names)})
        if trajectory:
            return simulate_traced(member, structure, numbers)
        if gates_only:
            return gate_loop.gate_metrics(member, structure, numbers), None
        from ..solver.member import member_metrics

        return member_metrics(member, structure, numbers), None

    def predict(theta):
        if conditions:
            metrics, traj = jax.vmap(solve_condition, in_axes=(None, 0))(theta, conditions)
        else:  # one condition: a batch of one
            metrics, traj = jax.tree.map(lambda x: x[None], solve_condition(theta, {}))
        out = jnp.zeros(len(column))
        for i, name in enumerate(obs.columns):
            rows = np.flatnonzero(column == i)
            if name in TRAJECTORY_COLUMNS:
                values = jax.vmap(jnp.interp)(times[rows], traj["t"][condition[rows]],
                                              traj[name][condition[rows]])  # fmt: skip
            else:
                values = metrics[name][condition[rows]]
            out = out.at[rows].set(values)
        return out

    return predict


class Solves:
    """The model's values and their Jacobian in θ for a batch of θ: one vmapped solve of
    every condition with a tangent per inferred parameter, compiled once per batch size.

    The sampler calls it through `jax.pure_callback`, so that the solve is compiled as a
    program of its own, once, and kept by the persistent cache: inlined, it is compiled
    into each of the sampler's copies of the log-density's gradient (the warmup's initial
    state and kernel, the draws' kernel), each as costly as this whole program
    (docs/sensitivities.md, "Bayesian calibration", has the compile times).
    """

    def __init__(self, config: BayesConfig):
        import jax

        predict = predictor(config)
        self.n_observations = len(config.observations.value)
        self.dim = len(config.priors)

        def values_and_jacobian(theta):
            jacobian, values = jax.jacfwd(lambda t: (lambda y: (y, y))(predict(t)),
                                          has_aux=True)(theta)  # fmt: skip
            return values, jacobian

        self._batched = jax.jit(jax.vmap(values_and_jacobian))
        self._compiled: dict[int, Any] = {}
        self.calls = 0  # members solved
        self.seconds = 0.0  # in the compiled solve, compiles not included

    def __call__(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import jax

        theta = np.asarray(theta, dtype=np.float64)
        flat = np.ascontiguousarray(theta.reshape(-1, self.dim))
        # Compiled ahead for its shape: the arrays a callback receives and the caller's
        # own would otherwise make `jit` trace and compile the solve twice.
        if len(flat) not in self._compiled:
            spec = jax.ShapeDtypeStruct(flat.shape, np.float64)
            self._compiled[len(flat)] = self._batched.lower(spec).compile()
        start = time.perf_counter()
        values, jacobian = jax.device_get(self._compiled[len(flat)](flat))
        self.seconds += time.perf_counter() - start
        self.calls += len(flat)
        lead = theta.shape[:-1]
        return (np.asarray(values).reshape(*lead, self.n_observations),
                np.asarray(jacobian).reshape(*lead, self.n_observations, self.dim))  # fmt: skip


def log_density(config: BayesConfig, solves: Solves | None = None, *, gradient: bool = True):
    """(log-density of the sampler's z, `Solves`): z holds u per inferred parameter, then
    log σ per inferred noise; the density is the posterior's up to a constant, with its
    gradient by forward-mode autodiff through the batched solve (a custom VJP).

    `gradient=False`: the density alone, its solve inlined (pure JAX, no tangents), for a
    gradient-free sampler (`benchmarks/bayes.py`'s emcee)."""
    import jax
    import jax.numpy as jnp

    obs = config.observations
    if not gradient:
        return _log_density(config, predictor(config)), None
    solves = Solves(config) if solves is None else solves
    d, n = len(config.priors), len(obs.value)
    shapes = (jax.ShapeDtypeStruct((n,), jnp.float64), jax.ShapeDtypeStruct((n, d), jnp.float64))

    def values_and_jacobian(theta):
        # Batched (the chains under vmap) into one call, one vmapped solve.
        return jax.pure_callback(solves, shapes, theta, vmap_method="broadcast_all")

    @jax.custom_vjp
    def model(theta):
        return values_and_jacobian(theta)[0]

    def model_fwd(theta):
        return values_and_jacobian(theta)

    def model_bwd(jacobian, cotangent):
        # A gate never reached gives NaN values and tangents; its observation makes the
        # density -inf, and its NaN tangent must not spoil the others' gradient.
        return (jnp.where(jnp.isfinite(jacobian), jacobian, 0.0).T @ cotangent,)

    model.defvjp(model_fwd, model_bwd)
    return _log_density(config, model), solves


def _log_density(config: BayesConfig, model):
    import jax.numpy as jnp

    obs = config.observations
    d = len(config.priors)
    column = jnp.asarray(obs.column)
    value = jnp.asarray(obs.value)
    fixed_sd = np.array([config.noise[c][1] if config.noise[c][0] == "sd" else np.nan
                         for c in obs.columns])  # fmt: skip
    # Per inferred noise: the columns it is the sd of, and its prior's scale.
    inferred_noise = [([obs.columns.index(c) for c in config.noise_columns(group)],
                       config.noise_scale(group)) for group in config.noise_inferred]  # fmt: skip
    signs = [(i, SIGNS.get(p.name)) for i, p in enumerate(config.priors)]
    names = config.inferred
    fixed = {**DEFAULTS, **config.base}

    def physical(theta):
        ok = jnp.array(True)
        for i, sign in signs:
            if sign == "positive":
                ok &= theta[i] > 0
            elif sign == "non-negative":
                ok &= theta[i] >= 0
        if "Fc" in names or "Fs" in names:  # Fc <= Fs (names.py)
            fc = theta[names.index("Fc")] if "Fc" in names else fixed["Fc"]
            fs = theta[names.index("Fs")] if "Fs" in names else fixed["Fs"]
            ok &= fc <= fs
        return ok

    def logdensity(z):
        u, log_sd = z[:d], z[d:]
        theta = jnp.stack([to_theta(p, u[i]) for i, p in enumerate(config.priors)])
        lp = sum(log_prior_u(p, u[i]) for i, p in enumerate(config.priors))
        sd = jnp.asarray(fixed_sd)
        for k, (cols, scale) in enumerate(inferred_noise):
            lp = lp + log_halfnormal_v(log_sd[k], scale)
            sd = sd.at[np.asarray(cols)].set(jnp.exp(log_sd[k]))
        ok = physical(theta)
        # A non-physical θ is never solved: the solve sees a safe stand-in, the density -inf.
        safe = jnp.where(ok, theta, jnp.stack([jnp.asarray(float(p.marginal().ppf(0.5)))
                                               for p in config.priors]))  # fmt: skip
        predicted = model(safe)
        # A gate not reached (NaN) makes the density -inf; the measured value stands in
        # for it so that no NaN reaches the gradient through the branch not taken.
        finite = ok & jnp.all(jnp.isfinite(predicted))
        predicted = jnp.where(jnp.isfinite(predicted), predicted, value)
        loglik = jnp.sum(_normal_logpdf_array(value, predicted, sd[column]))
        return jnp.where(finite, lp + loglik, -jnp.inf)

    return logdensity


def _normal_logpdf_array(x, mean, sd):
    import jax.numpy as jnp

    return -0.5 * ((x - mean) / sd) ** 2 - jnp.log(sd) - 0.5 * math.log(2 * math.pi)


def initial_positions(config: BayesConfig, rng: np.random.Generator) -> np.ndarray:
    """One start per chain: each prior's central half (quantiles 0.25-0.75), so that the
    chains start apart but where the model reaches its gates; noise sd at its scale."""
    z = []
    for prior in config.priors:
        theta = prior.marginal().ppf(rng.uniform(0.25, 0.75, config.chains))
        z.append(to_u(prior, theta))
    for group in config.noise_inferred:
        z.append(np.log(config.noise_scale(group) * rng.uniform(0.5, 1.0, config.chains)))
    return np.stack(z, axis=1)


# ---------------------------------------------------------------------------- sample


def _dtheta_du(prior: Prior, u: np.ndarray) -> np.ndarray:
    kind = prior.transform
    if kind == "identity":
        return np.ones_like(u)
    theta = np.asarray(to_theta(prior, u))
    if kind == "log":
        return theta
    low, high = _prior_bounds(prior)
    s = 1.0 / (1.0 + np.exp(-u))
    slope = (high - low) * s * (1.0 - s)
    return slope * theta if kind == "logit_log" else slope


def initial_inverse_mass(config: BayesConfig, solves: Solves, z0: np.ndarray) -> np.ndarray:
    """Per chain, the inverse of a Gauss-Newton curvature of the log-density at its start
    (the model's Jacobian weighted by the noise, plus the prior's), (chains, dim, dim).

    The likelihood is far narrower than the priors, so an identity start sends the
    warmup's first window to trees of the maximum depth until its step size shrinks; and
    its parameters trade off along ridges (C against the friction), which a dense mass
    matrix follows and a diagonal one does not."""
    d = len(config.priors)
    obs = config.observations
    u = z0[:, :d]
    theta = np.stack([np.asarray(to_theta(p, u[:, i])) for i, p in enumerate(config.priors)],
                     axis=1)  # fmt: skip
    _, jacobian = solves(theta)
    slope = np.stack([_dtheta_du(p, u[:, i]) for i, p in enumerate(config.priors)], axis=1)
    sd = np.array([config.noise[c][1] for c in obs.columns])[obs.column]
    weighted = np.nan_to_num(jacobian * slope[:, None, :] / sd[None, :, None])
    prior_curvature = [1 / p.values["sigma"] ** 2 if p.dist == "lognormal" else
                       1 / p.values["sd"] ** 2 if p.dist == "normal" else 0.5
                       for p in config.priors]  # fmt: skip
    counts = [2.0 * np.sum(np.isin(obs.column, [obs.columns.index(c) for c in
                                                 config.noise_columns(group)]))
              for group in config.noise_inferred]  # fmt: skip
    dim = d + len(counts)
    curvature = np.zeros((len(z0), dim, dim))
    curvature[:, :d, :d] = np.einsum("cki,ckj->cij", weighted, weighted)
    curvature[:, range(dim), range(dim)] += np.asarray(prior_curvature + counts)
    return np.linalg.inv(curvature)


def sample(config: BayesConfig, solves: Solves | None = None) -> dict[str, Any]:
    """Run the chains: warmup (per chain) and draws. On `config.workers` processes
    (`bayes_chains`: a group of chains each, vmapped together there), or here, every chain
    vmapped together, when it is 0 or 1 or `solves` (compiled in this process) is given.

    **Returns:** the draws in z (chains, draws, dim), the sampler's statistics per draw,
    gradient evaluations, and the compile and sampling seconds.
    """
    from . import bayes_chains

    groups = bayes_chains.groups(config.chains, bayes_chains.workers(config))
    if solves is not None or len(groups) == 1:
        solves = Solves(config) if solves is None else solves
        return {**sample_chains(config, range(config.chains), solves), "solves": solves,
                "workers": 0}  # fmt: skip
    return bayes_chains.sample_in_processes(config, groups)


def sample_chains(config: BayesConfig, chains, solves: Solves) -> dict[str, Any]:
    """Chains `chains` (indices into the config's `chains`) in this process, vmapped
    together: each with the key and start it has among all the config's chains, so that
    a group of chains draws the same in any process (`bayes_chains`)."""
    import blackjax
    import jax
    import jax.numpy as jnp

    chains = np.asarray(chains, dtype=int)
    logdensity, solves = log_density(config, solves)
    warmup_steps, draws, depth = config.warmup, config.draws, config.max_tree_depth

    def one_chain(key, z0, inverse_mass):
        warm_key, draw_key = jax.random.split(key)
        adaptation = blackjax.window_adaptation(
            blackjax.nuts, logdensity, target_acceptance_rate=config.target_accept,
            is_mass_matrix_diagonal=False, initial_inverse_mass_matrix=inverse_mass,
            max_num_doublings=depth)  # fmt: skip
        (state, parameters), warm_info = adaptation.run(warm_key, z0, num_steps=warmup_steps)
        kernel = blackjax.nuts(logdensity, **parameters)

        def step(state, key):
            state, info = kernel.step(key, state)
            return state, (state.position, state.logdensity, info.is_divergent,
                           info.num_integration_steps, info.num_trajectory_expansions,
                           info.acceptance_rate, info.energy)  # fmt: skip

        _, trace = jax.lax.scan(step, state, jax.random.split(draw_key, draws))
        warm_steps = jnp.sum(warm_info.info.num_integration_steps)
        return trace, parameters["step_size"], warm_steps

    keys = jax.random.split(jax.random.key(config.seed), config.chains)[chains]
    start = time.perf_counter()
    z0 = initial_positions(config, np.random.default_rng(config.seed))[chains]
    inverse_mass = jnp.asarray(initial_inverse_mass(config, solves, z0))
    z0 = jnp.asarray(z0)
    run = jax.jit(jax.vmap(one_chain))
    compiled = run.lower(keys, z0, inverse_mass).compile()
    compile_seconds = time.perf_counter() - start
    calls_before, seconds_before = solves.calls, solves.seconds
    start = time.perf_counter()
    trace, step_size, warm_steps = jax.block_until_ready(compiled(keys, z0, inverse_mass))
    seconds = time.perf_counter() - start
    position, lp, divergent, steps, depth_used, accept, energy = jax.device_get(trace)
    # Each integration step is one gradient (a solve of every condition with its
    # tangents); the chains' initial states add one each.
    gradients = int(np.sum(steps) + np.sum(warm_steps) + len(chains))
    return {
        "z": np.asarray(position),
        "lp": np.asarray(lp),
        "diverging": np.asarray(divergent),
        "n_steps": np.asarray(steps),
        "tree_depth": np.asarray(depth_used),
        "acceptance_rate": np.asarray(accept),
        "energy": np.asarray(energy),
        "step_size": np.asarray(step_size),
        "gradient_evaluations": gradients,
        # Solved members: the vmapped chains solve together until the last one's tree
        # is built, so this exceeds the gradients the chains use.
        "member_solves": solves.calls - calls_before,
        "compile_seconds": compile_seconds,
        "sampling_seconds": seconds,
        # Of which in the solves (the rest: the sampler's own work and the callbacks).
        "solve_seconds": solves.seconds - seconds_before,
        "batch": len(chains),  # the batch the solve is compiled for
    }


def draws_by_name(config: BayesConfig, z: np.ndarray) -> dict[str, np.ndarray]:
    """The draws of every sampled quantity in its own units, (chains, draws) each."""
    out = {}
    for i, prior in enumerate(config.priors):
        out[prior.name] = np.asarray(to_theta(prior, z[..., i]))
    for k, group in enumerate(config.noise_inferred):
        out[f"sd_{group}"] = np.exp(z[..., len(config.priors) + k])
    return out


def _arviz():
    with warnings.catch_warnings():  # arviz 0.23 announces its 1.0 refactor at import
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    return arviz


def inference_data(config: BayesConfig, samples: dict[str, Any]):
    """The draws as ArviZ InferenceData (posterior, sample_stats, observed_data)."""
    az = _arviz()
    obs = config.observations
    posterior = draws_by_name(config, samples["z"])
    chains = samples["z"].shape[0]
    stats = {k: samples[k] for k in ("lp", "diverging", "n_steps", "tree_depth",
                                     "acceptance_rate", "energy")}  # fmt: skip
    stats["step_size"] = np.broadcast_to(samples["step_size"][:, None],
                                         samples["lp"].shape).copy()  # fmt: skip
    observed = {"value": obs.value, "column": obs.column, "condition": obs.condition}
    if np.isfinite(obs.time).any():
        observed["time"] = obs.time
    idata = az.from_dict(
        posterior=posterior, sample_stats=stats, observed_data=observed,
        dims={k: ["observation"] for k in observed},
        attrs={"observed_columns": ",".join(obs.columns), "chains": chains},
    )  # fmt: skip
    return idata


def summarize(config: BayesConfig, samples: dict[str, Any], idata) -> dict[str, Any]:
    az = _arviz()
    draws = draws_by_name(config, samples["z"])
    r_hat = az.rhat(idata, method="rank")
    ess_bulk = az.ess(idata, method="bulk")
    ess_tail = az.ess(idata, method="tail")
    posterior = {}
    for name, values in draws.items():
        flat = values.ravel()
        q05, q50, q95 = np.quantile(flat, [0.05, 0.5, 0.95])
        posterior[name] = {
            "mean": float(flat.mean()), "sd": float(flat.std(ddof=1)), "q05": float(q05),
            "q50": float(q50), "q95": float(q95), "r_hat": float(r_hat[name]),
            "ess_bulk": float(ess_bulk[name]), "ess_tail": float(ess_tail[name]),
        }  # fmt: skip
    # The draw of highest posterior density in the parameters' own units (the sampler's
    # lp is in u, with the maps' log-Jacobians, which move its maximum).
    lp_theta = samples["lp"] - _log_jacobian(config, samples["z"])
    best = np.unravel_index(np.argmax(np.where(np.isfinite(lp_theta), lp_theta, -np.inf)),
                            lp_theta.shape)  # fmt: skip
    return {
        "posterior": posterior,
        "max_posterior_draw": {name: float(values[best]) for name, values in draws.items()},
        "divergences": int(samples["diverging"].sum()),
    }


def _log_jacobian(config: BayesConfig, z: np.ndarray) -> np.ndarray:
    total = np.zeros(z.shape[:-1])
    for i, prior in enumerate(config.priors):
        u = z[..., i]
        kind = prior.transform
        if kind == "log":
            total += u
        elif kind != "identity":
            low, high = _prior_bounds(prior)
            s = -np.logaddexp(0, -u) - np.logaddexp(0, u)  # log σ(u) + log(1 − σ(u))
            total += math.log(high - low) + s
            if kind == "logit_log":  # θ = exp(·): its log θ more
                total += np.log(np.asarray(to_theta(prior, u)))
    total += z[..., len(config.priors) :].sum(axis=-1)
    return total


# ------------------------------------------------------------------------------- run


def run(config: BayesConfig, out_dir: str | Path, solves: Solves | None = None) -> dict[str, Any]:
    """Sample the posterior; write design.json, posterior.nc and report/; return the
    summary (also `design.json`'s content). `solves`: one already compiled for `config`."""
    start = time.perf_counter()
    samples = sample(config, solves)
    idata = inference_data(config, samples)
    summary = summarize(config, samples, idata)
    posterior = summary["posterior"]
    problems = convergence_problems(config, summary)
    result = {
        "kind": "bayes",
        "config_path": config.path,
        "data": config.data_source,
        "fitted": {name: posterior[name]["q50"] for name in config.inferred},
        "status": "not_converged" if problems else "ok",
        "problems": problems,
        "iterations": config.warmup + config.draws,
        "chains": config.chains,
        "warmup": config.warmup,
        "draws": config.draws,
        **summary,
        "step_size": [float(s) for s in samples["step_size"]],
        "mean_tree_depth": float(samples["tree_depth"].mean()),
        "max_tree_depth_hits": int((samples["tree_depth"] >= config.max_tree_depth).sum()),
        "gradient_evaluations": samples["gradient_evaluations"],
        "member_solves": samples["member_solves"],
        "compile_seconds": samples["compile_seconds"],
        "sampling_seconds": samples["sampling_seconds"],
        "solve_seconds": samples["solve_seconds"],
        # Processes the chains ran on (0: this one), and their whole part of the wall.
        "workers": samples["workers"],
        "processes_seconds": samples.get("processes_seconds"),
        "observed_columns": list(config.observations.columns),
        "noise": {c: {k: v, **({"group": config.noise_groups[c]} if c in config.noise_groups
                               else {})} for c, (k, v) in config.noise.items()},  # fmt: skip
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    idata.to_netcdf(str(out / "posterior.nc"))
    bands = predictive(config, samples)
    result["wall_seconds"] = time.perf_counter() - start
    _report(config, result, samples, bands, out / "report")
    result["wall_seconds"] = time.perf_counter() - start
    (out / "design.json").write_text(json.dumps(result, indent=2) + "\n")
    for problem in problems:
        print(f"bayes: not converged: {problem}", file=sys.stderr)
    return result


def convergence_problems(config: BayesConfig, summary: dict[str, Any]) -> list[str]:
    """What says the chains have not converged (R-hat > 1.01, divergences), each with
    what to change; empty when none."""
    worst = max(v["r_hat"] for v in summary["posterior"].values())
    problems = []
    if not worst <= R_HAT_LIMIT:
        problems.append(f"R-hat {worst:.3f} > {R_HAT_LIMIT} (largest over the parameters): "
                        f"the chains disagree; raise warmup (now {config.warmup}) and draws "
                        f"(now {config.draws}), or narrow the priors")  # fmt: skip
    if summary["divergences"]:
        problems.append(f"{summary['divergences']} divergent transitions: the sampler's "
                        f"step is too long where the posterior curves; raise target_accept "
                        f"(now {config.target_accept:g}, e.g. 0.95), or reparametrize / "
                        f"narrow the priors")  # fmt: skip
    return problems


def predictive(config: BayesConfig, samples: dict[str, Any]) -> dict[str, np.ndarray]:
    """Bands of every observation: the model's 5/50/95 % over posterior draws, and the
    posterior predictive 5/95 % (with the noise drawn)."""
    z = samples["z"].reshape(-1, samples["z"].shape[-1])
    rng = np.random.default_rng(config.seed)
    pick = z[rng.choice(len(z), min(PREDICTIVE_DRAWS, len(z)), replace=False)]
    d = len(config.priors)
    theta = np.stack([np.asarray(to_theta(p, pick[:, i])) for i, p in
                      enumerate(config.priors)], axis=1)  # fmt: skip
    # In batches of the sampler's: the solve it compiled serves (loaded from the
    # persistent cache here when the chains ran in other processes).
    solves = samples.get("solves") or Solves(config)
    batch = samples["batch"]
    padded = np.concatenate([theta, np.repeat(theta[-1:], -len(theta) % batch, axis=0)])
    values = np.concatenate([solves(padded[i:i + batch])[0]
                             for i in range(0, len(padded), batch)])[:len(theta)]  # fmt: skip
    obs = config.observations
    sd = np.empty((len(pick), len(obs.columns)))
    for i, column in enumerate(obs.columns):
        kind, value = config.noise[column]
        sd[:, i] = value
        if kind == "sd_prior":
            sd[:, i] = np.exp(pick[:, d + config.noise_inferred.index(config.noise_group(column))])
    noisy = values + rng.standard_normal(values.shape) * sd[:, obs.column]
    with warnings.catch_warnings():  # a draw whose gate is never reached: NaN, skipped
        warnings.simplefilter("ignore", RuntimeWarning)
        model = np.nanquantile(values, [0.05, 0.5, 0.95], axis=0)
        band = np.nanquantile(noisy, [0.05, 0.95], axis=0)
    return {"model": model, "predictive": band}


def _report(config, result, samples, bands, report_dir: Path) -> None:
    from . import bayes_plots

    report_dir.mkdir(parents=True, exist_ok=True)
    draws = draws_by_name(config, samples["z"])
    bayes_plots.trace(draws, report_dir / "trace.png")
    bayes_plots.pair(draws, samples["diverging"], report_dir / "pair.png")
    bayes_plots.predictive(config.observations, bands, report_dir / "predictive.png")
    lines = [
        "# Bayesian calibration",
        "",
        f"Config `{config.path}`, data `{config.data_source}`: {config.chains} chains × "
        f"({config.warmup} warmup + {config.draws} draws), NUTS (BlackJAX).",
        "",
        f"**Status: {result['status']}**, {result['divergences']} divergences, "
        f"{result['gradient_evaluations']} gradient evaluations, "
        f"{result['sampling_seconds']:.1f} s sampling ({result['solve_seconds']:.1f} s of it "
        f"in the solves) + {result['compile_seconds']:.1f} s compile"
        + (f", the chains on {result['workers']} processes." if result["workers"]
           else " (the chains in one process)."),
        "",
    ]
    lines += [f"- {p}" for p in result["problems"]]
    if result["problems"]:
        lines.append("")
    lines += ["| parameter | mean | sd | 5 % | median | 95 % | R-hat | ESS bulk | ESS tail |",
              "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, s in result["posterior"].items():
        lines.append(f"| {name} | {s['mean']:.4g} | {s['sd']:.3g} | {s['q05']:.4g} | "
                     f"{s['q50']:.4g} | {s['q95']:.4g} | {s['r_hat']:.3f} | "
                     f"{s['ess_bulk']:.0f} | {s['ess_tail']:.0f} |")  # fmt: skip
    lines += ["", "![trace](trace.png)", "", "![pair](pair.png)", "",
              "Posterior predictive: the model's 90 % band over the posterior and the 90 % "
              "band of a new measurement (noise included), against the data.", "",
              "![predictive](predictive.png)", ""]  # fmt: skip
    (report_dir / "report.md").write_text("\n".join(lines))
