"""`lugre-jax report DIR`: tables and charts of a finished sweep, into DIR/report/.

`write_report` opens the sweep once (`_Sweep`) and joins the sections, one function each,
every one returning its Markdown lines and writing its own files beside: the header, the
inputs as given, where the members ended, the metrics asked for, the uncertainty summary
(specs, which input matters, convergence), the sensitivities, the Sobol indices. A new
section is one more function in that list.

Reproducible: the same sweep gives byte-identical CSVs. Every random choice is seeded
from the config and every reduction runs in member order; the CSVs carry `CSV_DIGITS`
significant digits (`write_csv`), since the last bits of a solve's derivatives and of
NumPy's sums depend on the CPU's instruction set (XLA compiles for the host, NumPy picks
its SIMD loops by CPU), and vanishing values (|x| < `ZERO`) are written as 0.

Every statistic is over the members with a value of its metric, whatever their status;
the members without one are counted by status. Values are shown in the units people read
(`names.unit_for_people`: pressures in bar); the results table and run.json keep SI (Pa).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..model.names import ALL_NAMES, DEFAULTS, is_metric, unit_for_people
from ..paths import check_output_dir
from ..solver.columns import derivative_name, elasticity_name
from ..sweep.results import check, load
from ..sweep.store import GLOBAL_SENSITIVITY
from ..uq import summary as uq_summary
from . import fan_charts

ZERO = 1e-12  # |x| below this is shown as 0: elasticities that vanish come out as ±1e-16
CSV_DIGITS = 7  # significant digits in the report's CSVs: the statistics carry no more
STATS_SHOWN = ("mean", "sd", "p05", "p50", "p95")
# What to change for the members of each status but `ok` (docs/model.md#status-values).
FIXES = {
    "end_of_stroke": "t1 longer than the stroke allows: the piston used stop_fraction of "
                     "V0/A2 first; shorten [simulation] t1 or lengthen the stroke (V0, "
                     "stop_fraction). Their peaks, the gates they passed and, where they "
                     "had settled, their plateau are kept",
    "max_steps": "the step budget ran out: raise [simulation] max_steps or [execution] "
                 "retry_max_steps",
    "nonfinite": "a state became non-finite: tighten rtol and atol or lower dt_max, and "
                 "check that these parameters are physical",
    "solver_failed": "the solve kept failing: run one of them alone with `lugre-jax "
                     "simulate --set NAME=VALUE ...` to look at it",
}  # fmt: skip


@dataclasses.dataclass
class _Sweep:
    """What every section reads: run.json, the table's columns shown, and the names."""

    root: Path
    run: dict
    table: pd.DataFrame
    varied: list[str]  # the parameters that vary across the members
    metrics: list[str]  # those asked for: [sensitivity] metrics, else every metric
    sensitivity: dict | None
    base: dict[str, float]  # every parameter's value where it is not varied
    log_names: tuple[str, ...]


def number(value) -> str:
    """A table cell: 4 significant digits, '0' below `ZERO`, '–' for none."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    if isinstance(value, bool | np.bool_ | str):
        return str(value)
    if isinstance(value, int | np.integer):
        return f"{int(value):,}"
    return "0" if abs(value) < ZERO else f"{float(value):.4g}"


def write_csv(frame: pd.DataFrame, path: Path) -> None:
    """A report table as CSV: floats to `CSV_DIGITS` significant digits, |x| < `ZERO` as 0."""
    frame = frame.copy()
    for column in frame.columns:
        if pd.api.types.is_float_dtype(frame[column]):
            values = frame[column].to_numpy(dtype=float)
            frame[column] = np.where(np.abs(values) < ZERO, 0.0, values)
    frame.to_csv(path, index=False, float_format=f"%.{CSV_DIGITS}g")


def markdown_table(frame: pd.DataFrame) -> str:
    head = "| " + " | ".join(frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(number(v) for v in row) + " |"
            for row in frame.itertuples(index=False)]  # fmt: skip
    return "\n".join([head, rule, *body])


def _interval_text(entry: dict, factor: float = 1.0) -> str:
    value, (lo, hi) = entry["value"], entry["interval"]
    if value is None or not np.isfinite(value):
        return "–"
    if lo is None or hi is None:
        return number(value * factor)
    return f"{number(value * factor)} [{number(lo * factor)}, {number(hi * factor)}]"


def missing_text(missing: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in missing.items()) or "none"


def _open(root: Path) -> _Sweep:
    run_path = root / "run.json"
    if not run_path.exists():
        raise FileNotFoundError(f"{run_path} not found: is {root} a finished sweep?")
    run = json.loads(run_path.read_text())
    # results.parquet, or a partitioned results/ dataset (named as in run.json)
    results = root / Path(run["results"]).name
    if not results.exists():
        raise FileNotFoundError(f"{results} not found: is {root} a finished sweep?")
    import pyarrow.dataset

    available = pyarrow.dataset.dataset(results).schema.names
    config = run["config"]
    sens = config.get("sensitivity")
    varied = [c for c in available if c in ALL_NAMES]
    every = [c for c in available if c not in varied and c not in ("member", "settled")
             and is_metric(c)]  # fmt: skip
    metrics = [m for m in sens["metrics"] if m in available] if sens else every
    spec = [m for m in config.get("spec") or {} if m in available]
    wanted = ["status", *varied, *metrics, *spec, "v_plateau"]
    if sens:
        for m in sens["metrics"]:
            for p in sens["wrt"]:
                wanted += [derivative_name(m, p), elasticity_name(m, p)]
    # Only the columns shown: a dataset too large for memory has many more.
    columns = [c for c in dict.fromkeys(wanted) if c in available]
    table = load(root, columns)  # a damaged page named, not pyarrow's traceback
    params = config.get("params") or {}
    log_names = tuple(name for name, entry in params.items()
                      if "log" in (entry.get("scale"), entry.get("dist", "")[:3]))  # fmt: skip
    base = {**DEFAULTS, **(config.get("base") or {})}
    return _Sweep(root, run, table, varied, metrics, sens, base, log_names)


def _header(sweep: _Sweep) -> list[str]:
    run = sweep.run
    counts = ", ".join(f"{k} {v:,}" for k, v in sorted(run["status_counts"].items()))
    return [f"# Sweep report: {run['config_path']}", "",
            f"{run['members']:,} members; status: {counts}. Statistics are over every member "
            "with a value of the metric, whatever its status; pressures in bar (the table "
            "and run.json keep Pa).", ""]  # fmt: skip


def _quantity(name: str, value) -> str:
    """'8 kg', '3 bar': a value of the column `name` with its unit, for people."""
    shown, factor = unit_for_people(name)
    return f"{number(value * factor)} {shown}".rstrip()


def _span(values, name: str) -> str:
    values = _finite(values)
    shown, factor = unit_for_people(name)
    if not len(values):
        return "–"
    return f"{number(values.min() * factor)}–{number(values.max() * factor)} {shown}".rstrip()


# Keys of a [params] table that are values of the parameter (shown in its unit); the
# others (sigma, count, scale) are numbers of their own.
_IN_PARAMETER_UNITS = ("low", "high", "mean", "sd", "median", "mode")


def _distribution_text(name: str, entry: dict) -> str:
    """'normal: mean 80 kg, sd 8 kg', 'uniform in log: low 300 bar, high 1e+04 bar': a
    [params] entry of run.json's config as given."""
    if entry.get("values") is not None:
        return "grid values " + ", ".join(_quantity(name, v) for v in entry["values"])
    dist = entry.get("dist") or ("uniform in log" if entry.get("scale") == "log" else "uniform")
    keys = [f"{k} {_quantity(name, entry[k])}" for k in _IN_PARAMETER_UNITS
            if entry.get(k) is not None]  # fmt: skip
    keys += [f"{k} {number(entry[k])}" for k in ("sigma", "count") if entry.get(k) is not None]
    if entry.get("dist") and entry.get("scale") == "log":
        keys.append("scale log")
    return f"{dist}: {', '.join(keys)}"


def _inputs_section(sweep: _Sweep, out: Path) -> list[str]:
    """The inputs as the config gave them: how the members were drawn, each varied
    parameter's distribution, the correlations, the specs, the shared values changed."""
    config = sweep.run["config"]
    draw = config["sweep"]
    n = f"{draw['n']:,} members" if draw.get("n") else "one member per row of its file"
    lines = ["## Inputs as given", "",
             f"Drawn by `{draw['method']}` (seed {draw['seed']}), {n}"
             + (f", of which {', '.join(f'{k:,}' for k in config['extensions'])} added by "
                "`--extend`" if config.get("extensions") else "") + "; t1 = "
             f"{number(config['simulation']['t1'])} s.", ""]  # fmt: skip
    params = config.get("params") or {}
    if params:
        frame = pd.DataFrame({"param": list(params),
                              "unit": [unit_for_people(p)[0] for p in params],
                              "distribution": [_distribution_text(p, e)
                                               for p, e in params.items()]})  # fmt: skip
        write_csv(frame, out / "inputs.csv")
        lines += [markdown_table(frame), ""]
    if config.get("correlation"):
        pairs = pd.DataFrame(config["correlation"], columns=["param", "with", "Spearman ρ"])
        lines += ["Correlations (Spearman's ρ, through a Gaussian copula):", "",
                  markdown_table(pairs), ""]  # fmt: skip
    for metric, limit in (config.get("spec") or {}).items():
        bounds = " and ".join(f"{sign} {_quantity(metric, limit[key])}"
                              for sign, key in (("≥", "low"), ("≤", "high"))
                              if limit.get(key) is not None)  # fmt: skip
        lines += [f"Spec: {metric} {bounds}.", ""]
    if config.get("base"):
        lines += ["Shared values changed from Table 1: "
                  + ", ".join(f"{k} = {_quantity(k, v)}" for k, v in config["base"].items())
                  + ".", ""]  # fmt: skip
    return lines


def _ended_section(sweep: _Sweep, out: Path) -> list[str]:
    """The members per status, where in parameter space each status but `ok` lies (the
    range of each varied parameter among its members, against the whole sweep's), and
    what to change."""
    table, status = sweep.table, sweep.table["status"]
    counts = status.value_counts()
    lines = ["## Where the members ended", ""]
    rows = []
    for name, count in counts.items():
        group = table[status == name]
        region = "; ".join(f"{p} {_span(group[p], p)} (all: {_span(table[p], p)})"
                           for p in sweep.varied)  # fmt: skip
        note = FIXES.get(str(name), "reached t1" if name == "ok" else "")
        if name == "end_of_stroke" and "v_plateau" in table:
            kept = int(np.isfinite(group["v_plateau"].to_numpy(float)).sum())
            note += (f" ({kept:,} of these {count:,} had settled by half their run and keep "
                     "v_plateau)")  # fmt: skip
        rows.append({"status": str(name), "members": int(count),
                     "where": region if name != "ok" else "–", "likely fix": note})  # fmt: skip
    frame = pd.DataFrame(rows)
    write_csv(frame, out / "status.csv")
    return [*lines, markdown_table(frame), ""]


def _statistics_row(sweep: _Sweep, metric: str) -> dict:
    """A metric's row: its unit, members with a value, without one by status, and the
    statistics (run.json's, with 95 % intervals; computed here for a partitioned table)."""
    shown, factor = unit_for_people(metric)
    entry = (sweep.run.get("summary") or {}).get(metric)
    if entry is None:
        values = sweep.table[metric].to_numpy(dtype=float)
        entry = uq_summary.describe({metric: values}, sweep.table["status"].to_numpy(),
                                    replicates=0)[metric]  # fmt: skip
    return {"metric": metric, "unit": shown, "members": entry["members"],
            "without value": missing_text(entry["missing"]),
            **{stat: _interval_text(entry[stat], factor) for stat in STATS_SHOWN}}  # fmt: skip


def _metrics_section(sweep: _Sweep, out: Path) -> list[str]:
    """A table of the metrics asked for (with counts), a figure of each against the
    varied parameters, and statistics.csv with every summarized column."""
    frame = pd.DataFrame([_statistics_row(sweep, m) for m in sweep.metrics])
    write_csv(frame, out / "metrics_summary.csv")
    summary = sweep.run.get("summary") or {}
    everything = [_statistics_row(sweep, c) for c, e in summary.items() if e["members"] > 0]
    write_csv(pd.DataFrame(everything or frame.to_dict("records")), out / "statistics.csv")
    asked = "in [sensitivity] metrics" if sweep.sensitivity else "every metric"
    lines = ["## Metrics", "",
             f"The metrics asked for ({asked}), over every member with a value. Intervals "
             "(95 %): the bootstrap for mean and sd, order statistics for quantiles "
             "(docs/sweeps.md); statistics.csv has every metric and derivative.", "",
             markdown_table(frame), ""]  # fmt: skip
    for metric in sweep.metrics:
        png = plots.metric_figure(sweep.table, metric, sweep.varied, out / f"scatter_{metric}.png",
                                  log_names=sweep.log_names)  # fmt: skip
        lines += [f"![{metric}]({png.name})", ""]
    return lines


def _uncertainty_sections(sweep: _Sweep, out: Path) -> list[str]:
    """Each spec's probability with its figure, which input's spread matters, and the
    convergence with the number of members (run.json's `spec`, `importance`,
    `convergence`)."""
    run, table, lines = sweep.run, sweep.table, []
    for metric, p in run.get("spec", {}).items():
        png = plots.spec_histogram(table[metric], p["low"], p["high"], out / f"spec_{metric}.png",
                                   metric=metric, probability=p)  # fmt: skip
        shown, factor = unit_for_people(metric)
        bounds = " and ".join(f"{name} {number(v * factor)} {shown}"
                              for name, v in (("≥", p["low"]), ("≤", p["high"]))
                              if v is not None)  # fmt: skip
        lo, hi = p["interval"]
        lines += [f"## P({metric} in spec): {p['probability']:.3f} [{lo:.3f}, {hi:.3f}]", "",
                  f"Spec: {metric} {bounds}. {p['inside']} of the {p['members']} members with "
                  f"a value are inside (Clopper-Pearson 95 % interval); members without a "
                  f"value: {missing_text(p['missing'])}. Counting those as outside: "
                  f"{p['probability_missing_as_outside']:.3f}.", "", f"![spec]({png.name})",
                  ""]  # fmt: skip
    for metric, rows in run.get("importance", {}).items():
        frame = pd.DataFrame(rows)
        write_csv(frame, out / f"importance_{metric}.csv")
        shown, factor = unit_for_people(metric)
        if "swing_1sd" in frame:
            frame[f"swing_1sd [{shown}]"] = frame.pop("swing_1sd") * factor
        if "sd_param" in frame:
            frame["sd_param"] = [_quantity(p, v) for p, v in
                                 zip(frame["param"], frame["sd_param"], strict=True)]  # fmt: skip
        lines += [f"## Which input's spread moves {metric}", "",
                  "rank_correlation: Spearman's ρ of the input with the metric over the "
                  "members (with correlated inputs it shows association, not cause); "
                  "swing_1sd: the metric's change for one sd of the input, from the autodiff "
                  "derivative (median over members).", "",
                  markdown_table(frame), ""]  # fmt: skip
    conv = run.get("convergence")
    if conv and len(conv["members"]) > 1:
        grown_from = _grown_from(sweep)
        png = plots.convergence(conv, out / "convergence.png", extended_from=grown_from)
        lines += ["## Convergence with the number of members", "", f"![convergence]({png.name})",
                  ""]  # fmt: skip
        if grown_from:
            lines += ["Dotted: where `--extend` added members to the sweep, extended from "
                      f"{', '.join(f'{k:,}' for k in grown_from)} members.", ""]  # fmt: skip
    return lines


def _grown_from(sweep: _Sweep) -> list[int]:
    """The member counts the sweep had before each `--extend`: run.json's, or its
    manifest's (a sweep finished before run.json kept them)."""
    kept = (sweep.run.get("convergence") or {}).get("grown_from")
    if kept is None:
        from ..sweep.extend import stages
        from ..sweep.store import SweepStore

        kept = stages(SweepStore(sweep.root))
    return [int(k) for k in kept]


def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def _elasticity_rows(table: pd.DataFrame, metric: str, names, floor: float = 0.0) -> pd.DataFrame:
    """Each parameter's elasticities over the members; one below `floor` in magnitude (the
    solver's rtol: a change the solve does not resolve) counts as 0."""
    rows = []
    for name in names:
        e = _finite(table[elasticity_name(metric, name)])
        e = np.where(np.abs(e) < floor, 0.0, e)
        # fsum: a sum that does not depend on the order or the CPU's SIMD loops.
        stats = ({"median": np.median(e), "p10": np.percentile(e, 10),
                  "p90": np.percentile(e, 90), "mean_abs": math.fsum(np.abs(e)) / len(e)}
                 if len(e)
                 else dict.fromkeys(("median", "p10", "p90", "mean_abs"), np.nan))  # fmt: skip
        rows.append({"param": name, "members": len(e), **stats})
    frame = pd.DataFrame(rows, columns=["param", "members", "median", "p10", "p90", "mean_abs"])
    return frame.sort_values("mean_abs", ascending=False, na_position="last").reset_index(drop=True)


def swing_rows(table: pd.DataFrame, metric: str, names) -> tuple[pd.DataFrame, float]:
    """The linear estimate of the tornado of `metric` (SI): for each parameter of `names`,
    the metric's value as the parameter goes from its 10th to its 90th percentile over the
    members, the others at their medians, to first order from the autodiff derivatives:
    y50 + ∂y/∂θ·(θq − θ50), with ∂y/∂θ the members' median derivative. Returns (rows,
    y50), widest swing first."""
    y50 = float(np.median(_finite(table[metric]))) if len(_finite(table[metric])) else np.nan
    rows = []
    for name in names:
        theta = _finite(table[name])
        slope = _finite(table[derivative_name(metric, name)])
        if not len(theta) or not len(slope):
            continue
        p10, p50, p90 = np.percentile(theta, [10, 50, 90])
        dy = float(np.median(slope))
        rows.append({"param": name, "p10": p10, "p90": p90, "low": y50 + dy * (p10 - p50),
                     "high": y50 + dy * (p90 - p50), "swing": dy * (p90 - p10)})  # fmt: skip
    frame = pd.DataFrame(rows, columns=["param", "p10", "p90", "low", "high", "swing"])
    order = frame["swing"].abs().sort_values(ascending=False).index
    return frame.loc[order].reset_index(drop=True), y50


def tornado_members(table: pd.DataFrame, names) -> dict[str, np.ndarray]:
    """The members a tornado re-solves: first every parameter of `names` at its median over
    the members, then, for each in turn, at its 10th and at its 90th percentile with the
    others at their medians (1 + 2 × len(names) members)."""
    quantiles = {name: np.percentile(_finite(table[name]), [10, 50, 90]) for name in names}
    columns = {name: np.full(1 + 2 * len(names), q[1]) for name, q in quantiles.items()}
    for i, name in enumerate(names):
        columns[name][1 + 2 * i : 3 + 2 * i] = quantiles[name][[0, 2]]
    return columns


def solve_members(sweep: _Sweep, members: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The metrics of `members` (the other parameters at the sweep's values), solved with
    the sweep's settings as one batch: one vmapped compile, whatever their number."""
    from ..model.params import Params
    from ..solver.batch import run_batch, stack
    from ..solver.columns import add_derived
    from ..solver.settings import SolverSettings

    settings = SolverSettings(**sweep.run["config"]["simulation"])
    metrics = run_batch(stack(members, Params.from_mapping(sweep.base)), settings)
    return add_derived({k: np.asarray(v) for k, v in metrics.items()}, ())


def solved_swing_rows(sweep: _Sweep, metric: str, names, solved: dict[str, np.ndarray],
                      solved_names) -> tuple[pd.DataFrame, float]:  # fmt: skip
    """The tornado of `metric` (SI) from the members of `tornado_members(table,
    solved_names)` re-solved (`solved`): for each parameter of `names` (some of
    `solved_names`), the metric at its p10 ("low") and its p90
    ("high"), the others at their medians, beside the linear estimate (`swing_rows`:
    "low_linear", "high_linear", "swing_linear"). Returns (rows, the metric at the
    medians), widest swing first."""
    linear, _ = swing_rows(sweep.table, metric, names)
    linear = linear.set_index("param")
    values = np.asarray(solved[metric], dtype=float)
    rows = []
    for name in names:
        if name not in linear.index:
            continue
        i = list(solved_names).index(name)
        low, high = values[1 + 2 * i], values[2 + 2 * i]
        rows.append({"param": name, "p10": linear.loc[name, "p10"],
                     "p90": linear.loc[name, "p90"], "low": low, "high": high,
                     "swing": high - low, "low_linear": linear.loc[name, "low"],
                     "high_linear": linear.loc[name, "high"],
                     "swing_linear": linear.loc[name, "swing"]})  # fmt: skip
    frame = pd.DataFrame(rows, columns=["param", "p10", "p90", "low", "high", "swing",
                                        "low_linear", "high_linear", "swing_linear"])  # fmt: skip
    # Widest first; a member without the metric (the end of the stroke) ranks by its estimate.
    width = frame["swing"].where(np.isfinite(frame["swing"]), frame["swing_linear"]).abs()
    order = width.sort_values(ascending=False, kind="stable").index
    return frame.loc[order].reset_index(drop=True), float(values[0])


# The linear estimate is shown beside a re-solved value that differs from it by more than
# this fraction of the widest swing.
LINEAR_SHOWN = 0.01


def _linear_text(row, factor: float, widest: float) -> str:
    ends = ((row["low"], row["low_linear"]), (row["high"], row["high_linear"]))
    if all(np.isfinite(a) and abs(a - b) <= LINEAR_SHOWN * widest for a, b in ends):
        return "same"
    return f"{number(row['low_linear'] * factor)} → {number(row['high_linear'] * factor)}"


def _tornado_lines(sweep: _Sweep, metric: str, names, out: Path, solved,
                   solved_names) -> list[str]:  # fmt: skip
    rows, centre = solved_swing_rows(sweep, metric, names, solved, solved_names)
    if rows.empty or not np.isfinite(rows[["low", "high"]].to_numpy(float)).any():
        return [f"No member has {metric} and its derivatives: no tornado.", ""]
    write_csv(rows, out / f"swing_{metric}.csv")
    shown, factor = unit_for_people(metric)
    y50 = centre if np.isfinite(centre) else float(np.median(_finite(sweep.table[metric])))
    png = plots.tornado(rows, out / f"tornado_{metric}.png", metric=metric, centre=y50,
                        title=f"{metric} re-solved with each parameter at its p10 and its p90, "
                        "the others at their medians")  # fmt: skip
    widest = float(np.nanmax(np.abs(rows["swing"].to_numpy(float)))) or 1.0
    frame = pd.DataFrame({
        "param": rows["param"],
        "p10 → p90": [f"{number(a * unit_for_people(p)[1])} → {_quantity(p, b)}"
                      for p, a, b in zip(rows["param"], rows["p10"], rows["p90"], strict=True)],
        f"{metric} at p10 [{shown}]": rows["low"] * factor,
        f"at p90 [{shown}]": rows["high"] * factor,
        f"swing [{shown}]": rows["swing"] * factor,
        f"linear estimate [{shown}]": [_linear_text(row, factor, widest)
                                       for _, row in rows.iterrows()],
    })  # fmt: skip
    return [f"![tornado]({png.name})", "",
            f"The swing of {metric} ({number(y50 * factor)} {shown} with every parameter at "
            "its median) as each varied parameter goes from its 10th to its 90th percentile "
            "over the members, the others at their medians: each end solved again "
            f"({2 * len(solved_names) + 1} members, one batch). Beside it, where it differs "
            f"by more than {LINEAR_SHOWN:.0%} of the widest swing, the linear estimate from the "
            "members' median autodiff derivative ∂y/∂θ times the parameter's p10-p90 range.",
            "", markdown_table(frame), ""]  # fmt: skip


def _sensitivity_sections(sweep: _Sweep, out: Path) -> list[str]:
    """Per metric with sensitivities: the tornado in the metric's unit, the elasticities
    to the varied parameters, and, apart, to the parameters only differentiated."""
    sens = sweep.sensitivity
    if not sens:
        return []
    lines = []
    floor = float(sweep.run["config"]["simulation"]["rtol"])
    tornado = [p for p in sweep.varied if p in sens["wrt"]]
    solved = solve_members(sweep, tornado_members(sweep.table, tornado)) if tornado else {}
    for metric in sens["metrics"]:
        wrt = [p for p in sens["wrt"] if elasticity_name(metric, p) in sweep.table]
        varied = [p for p in wrt if p in sweep.varied]
        fixed = [p for p in wrt if p not in sweep.varied]
        lines += [f"## Elasticities of {metric}", ""]
        if varied:
            lines += _tornado_lines(sweep, metric, varied, out, solved, tornado)
            summary = _elasticity_rows(sweep.table, metric, varied, floor)
            write_csv(summary, out / f"elasticities_{metric}.csv")
            lines += ["Elasticity (θ/y)·∂y/∂θ [-] to each varied parameter over the members "
                      "with a value (median, 10-90 %; below the solver's rtol "
                      f"{floor:g}, what the solve does not resolve: 0):", "",
                      markdown_table(summary),
                      ""]  # fmt: skip
        if fixed:
            summary = _elasticity_rows(sweep.table, metric, fixed, floor)
            summary.insert(1, "value", [_quantity(p, sweep.base[p]) for p in summary["param"]])
            write_csv(summary, out / f"elasticities_fixed_{metric}.csv")
            lines += [f"Differentiated only, not varied (each at its one value): the "
                      f"elasticity of {metric} there.", "", markdown_table(summary),
                      ""]  # fmt: skip
    return lines


def _sobol_sections(sweep: _Sweep, out: Path) -> list[str]:
    global_path = sweep.root / GLOBAL_SENSITIVITY
    if not global_path.exists():
        return []
    analysis = json.loads(global_path.read_text())
    lines = []
    for entry, dgsm in zip(analysis["sobol"], analysis["dgsm"], strict=True):
        metric = entry["metric"]
        if not entry["computed"]:
            reason = entry.get("reason", f"{entry['failed_members']} failed members")
            lines += [f"## Sobol indices of {metric}", "", f"Not computed: {reason}.", ""]
            continue
        frame = pd.DataFrame({k: entry[k] for k in ("S1", "S1_conf", "ST", "ST_conf")},
                             index=entry["params"])
        frame = frame.rename_axis("param").reset_index()
        bounds = dict(zip(dgsm["params"], dgsm["ST_upper_bound"], strict=True))
        frame["DGSM_ST_bound"] = [bounds.get(p, np.nan) for p in frame["param"]]
        write_csv(frame, out / f"sobol_{metric}.csv")
        png = plots.sobol_bars(frame, out / f"sobol_{metric}.png",
                               title=f"Sobol indices of {metric} (95 % intervals)")  # fmt: skip
        dropped = entry.get("dropped_blocks", 0)
        note = ([f"{dropped} of {entry['blocks']} Saltelli blocks were dropped (a member "
                 f"of each has no {metric}: {entry['failed_members']} members): the "
                 "indices are those of the inputs where members finish.", ""]
                if dropped else [])  # fmt: skip
        lines += [f"## Sobol indices of {metric}", "", *note, f"![sobol]({png.name})", "",
                  markdown_table(frame), ""]  # fmt: skip
    return lines


def _trajectory_sections(sweep: _Sweep, out: Path) -> list[str]:
    return fan_charts.report_section(sweep.root, out)  # none without saved trajectories


SECTIONS = (_inputs_section, _ended_section, _metrics_section, _uncertainty_sections,
            _sensitivity_sections, _sobol_sections, _trajectory_sections)  # fmt: skip


def write_report(sweep_dir: str | Path) -> Path:
    """Write DIR/report/report.md with its PNGs and CSV tables; return the Markdown path.

    Raises `results.NotASweep` (a FileNotFoundError) where DIR holds no finished sweep,
    `DamagedFile` where a file it reads is damaged, before anything is written."""
    check(sweep_dir)
    check_output_dir(Path(sweep_dir) / "report", "report's directory")
    sweep = _open(Path(sweep_dir))
    out = sweep.root / "report"
    out.mkdir(exist_ok=True)
    lines = _header(sweep)
    for section in SECTIONS:
        lines += section(sweep, out)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
