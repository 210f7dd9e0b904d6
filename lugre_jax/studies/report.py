"""`lugre-jax report DIR`: tables and charts of a finished sweep, into DIR/report/.

`write_report` opens the sweep once (`_Sweep`) and joins the sections, one function each,
every one returning its Markdown lines and writing its own files beside: the header,
where the members ended, the metrics asked for, the uncertainty summary (specs, which
input matters, convergence), the sensitivities, the Sobol indices. A new section is one
more function in that list.

Every statistic is over the members with a value of its metric, whatever their status;
the members without one are counted by status. Values are shown in the units people read
(`names.unit_for_people`: pressures in bar); the results table and run.json keep SI (Pa).
"""

from __future__ import annotations

import dataclasses
import json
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
    frame.to_csv(out / "status.csv", index=False)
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
    frame.to_csv(out / "metrics_summary.csv", index=False)
    summary = sweep.run.get("summary") or {}
    everything = [_statistics_row(sweep, c) for c, e in summary.items() if e["members"] > 0]
    pd.DataFrame(everything or frame.to_dict("records")).to_csv(out / "statistics.csv",
                                                                 index=False)  # fmt: skip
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
        frame.to_csv(out / f"importance_{metric}.csv", index=False)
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
        png = plots.convergence(conv, out / "convergence.png")
        lines += ["## Convergence with the number of members", "", f"![convergence]({png.name})",
                  ""]  # fmt: skip
    return lines


def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def _elasticity_rows(table: pd.DataFrame, metric: str, names) -> pd.DataFrame:
    rows = []
    for name in names:
        e = _finite(table[elasticity_name(metric, name)])
        stats = ({"median": np.median(e), "p10": np.percentile(e, 10),
                  "p90": np.percentile(e, 90), "mean_abs": np.mean(np.abs(e))} if len(e)
                 else dict.fromkeys(("median", "p10", "p90", "mean_abs"), np.nan))  # fmt: skip
        rows.append({"param": name, "members": len(e), **stats})
    frame = pd.DataFrame(rows, columns=["param", "members", "median", "p10", "p90", "mean_abs"])
    return frame.sort_values("mean_abs", ascending=False, na_position="last").reset_index(drop=True)


def swing_rows(table: pd.DataFrame, metric: str, names) -> tuple[pd.DataFrame, float]:
    """The real tornado of `metric` (SI): for each parameter of `names`, the metric's value
    as the parameter goes from its 10th to its 90th percentile over the members, the others
    at their medians, to first order from the autodiff derivatives: y50 + ∂y/∂θ·(θq − θ50),
    with ∂y/∂θ the members' median derivative. Returns (rows, y50), widest swing first."""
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


def _tornado_lines(sweep: _Sweep, metric: str, names, out: Path) -> list[str]:
    rows, y50 = swing_rows(sweep.table, metric, names)
    if rows.empty or not np.isfinite(y50):
        return [f"No member has {metric} and its derivatives: no tornado.", ""]
    rows.to_csv(out / f"swing_{metric}.csv", index=False)
    shown, factor = unit_for_people(metric)
    png = plots.tornado(rows, out / f"tornado_{metric}.png", metric=metric, centre=y50,
                        title=f"{metric} as each parameter goes from its p10 to its p90, the "
                        "others at their medians")  # fmt: skip
    frame = pd.DataFrame({
        "param": rows["param"],
        "p10 → p90": [f"{number(a * unit_for_people(p)[1])} → {_quantity(p, b)}"
                      for p, a, b in zip(rows["param"], rows["p10"], rows["p90"], strict=True)],
        f"{metric} at p10 [{shown}]": rows["low"] * factor,
        f"at p90 [{shown}]": rows["high"] * factor,
        f"swing [{shown}]": rows["swing"] * factor,
    })  # fmt: skip
    return [f"![tornado]({png.name})", "",
            f"The swing of {metric} (median {number(y50 * factor)} {shown}) as each varied "
            "parameter goes from its 10th to its 90th percentile over the members, the others "
            "at their medians: to first order, from the members' median autodiff derivative "
            "∂y/∂θ times the parameter's p10-p90 range (not from the table).", "",
            markdown_table(frame), ""]  # fmt: skip


def _sensitivity_sections(sweep: _Sweep, out: Path) -> list[str]:
    """Per metric with sensitivities: the tornado in the metric's unit, the elasticities
    to the varied parameters, and, apart, to the parameters only differentiated."""
    sens = sweep.sensitivity
    if not sens:
        return []
    lines = []
    for metric in sens["metrics"]:
        wrt = [p for p in sens["wrt"] if elasticity_name(metric, p) in sweep.table]
        varied = [p for p in wrt if p in sweep.varied]
        fixed = [p for p in wrt if p not in sweep.varied]
        lines += [f"## Elasticities of {metric}", ""]
        if varied:
            lines += _tornado_lines(sweep, metric, varied, out)
            summary = _elasticity_rows(sweep.table, metric, varied)
            summary.to_csv(out / f"elasticities_{metric}.csv", index=False)
            lines += ["Elasticity (θ/y)·∂y/∂θ [-] to each varied parameter over the members "
                      "with a value (median, 10-90 %):", "", markdown_table(summary),
                      ""]  # fmt: skip
        if fixed:
            summary = _elasticity_rows(sweep.table, metric, fixed)
            summary.insert(1, "value", [_quantity(p, sweep.base[p]) for p in summary["param"]])
            summary.to_csv(out / f"elasticities_fixed_{metric}.csv", index=False)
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
        frame.to_csv(out / f"sobol_{metric}.csv", index=False)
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


SECTIONS = (_ended_section, _metrics_section, _uncertainty_sections, _sensitivity_sections,
            _sobol_sections, _trajectory_sections)  # fmt: skip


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
