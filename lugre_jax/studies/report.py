"""`lugre-jax report DIR`: tables and charts of a finished sweep, into DIR/report/."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..solver.columns import elasticity_name
from ..sweep.store import GLOBAL_SENSITIVITY
from . import fan_charts

SUMMARY_METRICS = ("v_plateau", "v_peak", "p2_peak", "t_settle")


def _elasticity_summary(table: pd.DataFrame, metric: str, wrt) -> pd.DataFrame:
    ok = table[table["status"] == "ok"]
    rows = []
    for name in wrt:
        e = ok[elasticity_name(metric, name)].to_numpy(dtype=float)
        e = e[np.isfinite(e)]
        rows.append(
            {
                "param": name,
                "median": np.median(e),
                "p10": np.percentile(e, 10),
                "p90": np.percentile(e, 90),
                "mean_abs": np.mean(np.abs(e)),
            }
        )
    summary = pd.DataFrame(rows)
    return summary.sort_values("mean_abs", ascending=False).reset_index(drop=True)


def _markdown_table(frame: pd.DataFrame) -> str:
    head = "| " + " | ".join(frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = [
        "| " + " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in row) + " |"
        for row in frame.itertuples(index=False)
    ]
    return "\n".join([head, rule, *body])


def _interval_text(entry: dict) -> str:
    lo, hi = entry["interval"]
    if entry["value"] is None:
        return "–"
    if lo is None or hi is None:
        return f"{entry['value']:.4g}"
    return f"{entry['value']:.4g} [{lo:.4g}, {hi:.4g}]"


def _missing_text(missing: dict) -> str:
    return ", ".join(f"{k} {v}" for k, v in missing.items()) or "none"


def _uncertainty_sections(run: dict, table: pd.DataFrame, out: Path) -> list[str]:
    """The summary's statistics with intervals, each spec's probability with its figure,
    which input's spread matters, and the convergence with the number of members."""
    if "summary" not in run:
        return []
    lines = ["## Statistics with 95 % intervals (every member with a value)", ""]
    rows = []
    for column, entry in run["summary"].items():
        if column.startswith("d_") or entry["members"] == 0:
            continue
        rows.append({"metric": column, "members": entry["members"],
                     "without value": _missing_text(entry["missing"]),
                     **{stat: _interval_text(entry[stat])
                        for stat in ("mean", "sd", "p05", "p50", "p95")}})  # fmt: skip
    frame = pd.DataFrame(rows)
    frame.to_csv(out / "statistics.csv", index=False)
    lines += ["Intervals: the bootstrap for mean and sd, order statistics for quantiles "
              "(docs/sweeps.md).", "", _markdown_table(frame), ""]  # fmt: skip
    for metric, p in run.get("spec", {}).items():
        png = plots.spec_histogram(table[metric], p["low"], p["high"], out / f"spec_{metric}.png",
                                   metric=metric, probability=p)  # fmt: skip
        bounds = " and ".join(f"{name} {v:g}" for name, v in (("≥", p["low"]), ("≤", p["high"]))
                              if v is not None)  # fmt: skip
        lo, hi = p["interval"]
        lines += [f"## P({metric} in spec): {p['probability']:.3f} [{lo:.3f}, {hi:.3f}]", "",
                  f"Spec: {metric} {bounds}. {p['inside']} of the {p['members']} members with "
                  f"a value are inside (Clopper-Pearson 95 % interval); members without a "
                  f"value: {_missing_text(p['missing'])}. Counting those as outside: "
                  f"{p['probability_missing_as_outside']:.3f}.", "", f"![spec]({png.name})",
                  ""]  # fmt: skip
    for metric, rows in run.get("importance", {}).items():
        frame = pd.DataFrame(rows)
        frame.to_csv(out / f"importance_{metric}.csv", index=False)
        lines += [f"## Which input's spread moves {metric}", "",
                  "rank_correlation: Spearman's ρ of the input with the metric over the "
                  "members (with correlated inputs it shows association, not cause); "
                  "swing_1sd: the metric's change for one sd of the input, from the autodiff "
                  "derivative (median over members), in the metric's unit.", "",
                  _markdown_table(frame), ""]  # fmt: skip
    conv = run.get("convergence")
    if conv and len(conv["members"]) > 1:
        png = plots.convergence(conv, out / "convergence.png")
        lines += ["## Convergence with the number of members", "", f"![convergence]({png.name})",
                  ""]  # fmt: skip
    return lines


def write_report(sweep_dir: str | Path) -> Path:
    """Write DIR/report/report.md with its PNGs and CSV tables; return the Markdown path."""
    root = Path(sweep_dir)
    run_path = root / "run.json"
    if not run_path.exists():
        raise FileNotFoundError(f"{run_path} not found: is {root} a finished sweep?")
    run = json.loads(run_path.read_text())
    # results.parquet, or a partitioned results/ dataset (named as in run.json)
    results = root / Path(run["results"]).name
    if not results.exists():
        raise FileNotFoundError(f"{results} not found: is {root} a finished sweep?")
    sens = run["config"].get("sensitivity")
    # Only the columns shown: a dataset too large for memory has few of them.
    spec = run["config"].get("spec") or {}
    wanted = ["status", *SUMMARY_METRICS, *(m for m in spec if m not in SUMMARY_METRICS)]
    if sens:
        wanted += [elasticity_name(m, p) for m in sens["metrics"] for p in sens["wrt"]]
    table = pd.read_parquet(results, columns=list(dict.fromkeys(wanted)))
    out = root / "report"
    out.mkdir(exist_ok=True)
    lines = [
        f"# Sweep report: {run['config_path']}",
        "",
        f"{run['members']} members; status: "
        + ", ".join(f"{k} {v}" for k, v in sorted(run["status_counts"].items())),
        "",
    ]
    ok = table[table["status"] == "ok"]
    describe = ok[list(SUMMARY_METRICS)].describe().T.reset_index()
    describe = describe.rename(columns={"index": "metric"})
    describe.to_csv(out / "metrics_summary.csv", index=False)
    lines += ["## Metrics (ok members)", "", _markdown_table(describe), ""]
    lines += _uncertainty_sections(run, table, out)

    if sens:
        for metric in sens["metrics"]:
            summary = _elasticity_summary(table, metric, sens["wrt"])
            summary.to_csv(out / f"elasticities_{metric}.csv", index=False)
            png = plots.tornado(
                summary,
                out / f"tornado_{metric}.png",
                title=f"elasticity of {metric} (median, 10-90 % of members)",
            )
            lines += [
                f"## Elasticities of {metric}",
                "",
                f"![tornado]({png.name})",
                "",
                _markdown_table(summary),
                "",
            ]
    global_path = root / GLOBAL_SENSITIVITY
    if global_path.exists():
        analysis = json.loads(global_path.read_text())
        for entry, dgsm in zip(analysis["sobol"], analysis["dgsm"], strict=True):
            metric = entry["metric"]
            if not entry["computed"]:
                reason = entry.get("reason", f"{entry['failed_members']} failed members")
                lines += [f"## Sobol indices of {metric}", "", f"Not computed: {reason}.", ""]
                continue
            frame = (
                pd.DataFrame(
                    {k: entry[k] for k in ("S1", "S1_conf", "ST", "ST_conf")}, index=entry["params"]
                )
                .rename_axis("param")
                .reset_index()
            )
            bounds = dict(zip(dgsm["params"], dgsm["ST_upper_bound"], strict=True))
            frame["DGSM_ST_bound"] = [bounds.get(p, np.nan) for p in frame["param"]]
            frame.to_csv(out / f"sobol_{metric}.csv", index=False)
            png = plots.sobol_bars(
                frame,
                out / f"sobol_{metric}.png",
                title=f"Sobol indices of {metric} (95 % intervals)",
            )
            dropped = entry.get("dropped_blocks", 0)
            note = ([f"{dropped} of {entry['blocks']} Saltelli blocks were dropped (a member "
                     f"of each has no {metric}: {entry['failed_members']} members): the "
                     "indices are those of the inputs where members finish.", ""]
                    if dropped else [])  # fmt: skip
            lines += [
                f"## Sobol indices of {metric}",
                "",
                *note,
                f"![sobol]({png.name})",
                "",
                _markdown_table(frame),
                "",
            ]
    lines += fan_charts.report_section(root, out)
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
