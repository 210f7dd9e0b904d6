"""A Bayesian calibration's config: `[design]` with `kind = "bayes"`, read and checked
before any work (`ConfigError` with the file and the key).

- Priors per `[design.infer.NAME]`: distribution tables as a sweep's `[params]` takes
  them, read by `uq.tables` (the same words for the same mistakes).
- The measurements: the paper's Tables 2-4, or a CSV file of conditions (parameter
  columns), observed metrics (gate times, ...) or a trajectory (t with x or v).
- `[design.noise]`: per observed column a fixed sd or a half-normal prior on it,
  columns of one `group` sharing it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from ...config_io import (
    ConfigError,
    check_keys,
    from_table,
    number,
    parameter_tables,
    parse_shared,
    readable,
)
from ...model.names import ALL_NAMES, DEFAULTS, physical_problems, suggest
from ...solver.columns import NOT_DIFFERENTIABLE, metric_names
from ...solver.settings import SolverSettings
from ...uq import distributions as dists
from ...uq import tables

# The paper's Tables 2-4 (five runs each) at the gate pairs `sweeps/calibrate_paper.toml`
# assumes (docs/model.md says why): the times the calibration fits.
PAPER_GATES = ((0.050, 0.110), (0.070, 0.130), (0.120, 0.180))
PAPER_TIMES = (
    (1.040, 1.125, 1.070, 1.062, 1.088),  # Table 2, beginning of the stroke
    (0.982, 0.963, 0.975, 0.946, 0.955),  # Table 3, middle
    (0.960, 0.952, 0.966, 0.986, 0.967),  # Table 4, end
)
TRAJECTORY_COLUMNS = ("x", "v")
_DESIGN_KEYS = ("kind", "data", "chains", "warmup", "draws", "seed", "target_accept",
                "max_tree_depth", "workers", "infer", "noise")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Prior:
    """The prior of one inferred parameter: its distribution table, read."""

    name: str
    table: tables.DistributionTable

    @property
    def marginal(self) -> dists.Marginal:
        return self.table.marginal


@dataclasses.dataclass(frozen=True)
class Observations:
    """Every measured value, flat: its column, its condition, its value (and time, for a
    trajectory sample; NaN otherwise). `conditions` holds the parameters that vary
    between conditions, one value per condition; `labels` names each measurement for
    people (the paper's run, or the CSV file's row)."""

    columns: tuple[str, ...]
    column: np.ndarray  # int, per observation: index into `columns`
    condition: np.ndarray  # int, per observation
    value: np.ndarray
    time: np.ndarray
    conditions: dict[str, np.ndarray]
    n_conditions: int
    labels: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class BayesConfig:
    """A `kind = "bayes"` study, read and checked (`load`)."""

    path: str
    kind: str
    priors: tuple[Prior, ...]
    noise: dict[str, tuple[str, float]]  # column → ("sd", value) or ("sd_prior", scale)
    data_source: str  # "paper", or the CSV file as the config names it
    observations: Observations
    base: dict[str, float]
    simulation: SolverSettings
    chains: int = 4
    warmup: int = 500
    draws: int = 1000
    seed: int = 0
    target_accept: float = 0.8
    max_tree_depth: int = 10
    workers: int | None = None  # processes for the chains; None: one per core (`chains`)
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


def load(path: Path, raw: dict[str, Any]) -> BayesConfig:
    """Read and check a `kind = "bayes"` design config; `ConfigError` on bad input."""
    check_keys(path, "", raw, ("design", "base", "simulation"))
    design = raw["design"]
    check_keys(path, "design.", design, _DESIGN_KEYS)
    base, settings = parse_shared(path, raw)
    simulation = raw.get("simulation", {})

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
    members.update({p.name: float(p.marginal.ppf(0.5)) for p in priors})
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
    priors = []
    none = "needs a prior per inferred parameter: [design.infer.NAME] with dist and its keys"
    for name, key, spec in parameter_tables(path, "design.infer", table, none):
        if name in base:
            raise ConfigError(path, f"base.{name}", "is inferred: its prior replaces a base "
                              "value")  # fmt: skip
        priors.append(Prior(name, from_table(path, key, tables.read, spec, name)))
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
    labels = tuple(f"run {k + 1}" for times in PAPER_TIMES for k in range(len(times)))
    return Observations(columns, column, np.zeros(len(value), dtype=int), value,
                        np.full(len(value), np.nan), {}, 1, labels)  # fmt: skip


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
    column, condition, value, times, labels = [], [], [], [], []
    for i, name in enumerate(columns):
        keep = np.isfinite(numeric[name])
        column.append(np.full(keep.sum(), i))
        condition.append(condition_of_row.ravel()[keep])
        value.append(numeric[name][keep])
        times.append(numeric["t"][keep] if trajectory else np.full(keep.sum(), np.nan))
        # The file's line (its header is line 1), as the errors above count rows.
        labels += [f"row {row + 2}" for row in np.flatnonzero(keep)]
    if not sum(len(v) for v in value):
        raise ConfigError(path, key, f"{file}: no measured value")
    return Observations(
        columns, np.concatenate(column), np.concatenate(condition), np.concatenate(value),
        np.concatenate(times), {c: unique[:, j] for j, c in enumerate(conditions)},
        len(unique), tuple(labels),
    )  # fmt: skip
