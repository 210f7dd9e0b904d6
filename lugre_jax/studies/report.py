"""`lugre-jax report DIR`: tables and charts of a finished sweep, into DIR/report/."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..solver.columns import elasticity_name
from ..sweep.store import GLOBAL_SENSITIVITY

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
    wanted = ["status", *SUMMARY_METRICS]
    if sens:
        wanted += [elasticity_name(m, p) for m in sens["metrics"] for p in sens["wrt"]]
    table = pd.read_parquet(results, columns=wanted)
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
                lines += [
                    f"## Sobol indices of {metric}",
                    "",
                    f"Not computed: {entry['failed_members']} failed members.",
                    "",
                ]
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
            lines += [
                f"## Sobol indices of {metric}",
                "",
                f"![sobol]({png.name})",
                "",
                _markdown_table(frame),
                "",
            ]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
