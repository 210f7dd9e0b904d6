"""`lugre-jax reproduce`: the paper's Figs. 6-7 and Tables 2-4 set against the model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..model.params import Params
from ..model.steady import steady_state
from ..paths import check_output_dir
from ..solver.member import simulate
from . import paper

T1 = 4.5  # s: long enough to pass the last pair of gates (180 mm); ends at end of stroke
T1_PLATEAU = 2.0  # s: the plateau is read here, as in `simulate`


def _ripple(traj, t_from: float = 0.1) -> float:
    """Half peak-to-peak of the acceleration after the start-up transient [m/s²]."""
    late = traj["t"] >= t_from
    a = traj["a"][late]
    return float(0.5 * (a.max() - a.min()))


def reproduce(out_dir: str | Path) -> dict:
    """Write figures and comparison tables to `out_dir`; return the summary as a dict
    (`PathError` first where `out_dir` cannot be written)."""
    out = check_output_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    table1 = Params()
    c_fit = paper.parameter_for_plateau("C", paper.REPORTED_PLATEAU, table1)
    m_fit = paper.parameter_for_plateau("m", paper.REPORTED_PLATEAU, table1)
    cases = {
        "Table 1 (C = 0.337e-6)": table1,
        f"C = {c_fit:.4g} (plateau 0.061 m/s)": table1.replace(C=c_fit),
    }
    runs = {
        label: simulate(p, t1=T1, n_save=int(T1 * 1000) + 1, gates=paper.gate_pairs())
        for label, p in cases.items()
    }
    plateau = {label: simulate(p, t1=T1_PLATEAU).metrics for label, p in cases.items()}

    velocity = {label: (r.trajectory["t"], r.trajectory["v"]) for label, r in runs.items()}
    accel = {label: (r.trajectory["t"], r.trajectory["a"]) for label, r in runs.items()}
    plots.curves(
        velocity,
        out / "fig7_velocity.png",
        ylabel="velocity v [m/s]",
        title="Fig. 7 reproduced: piston velocity",
        hlines={"paper: 0.061 m/s": paper.REPORTED_PLATEAU},
    )
    plots.curves(
        accel,
        out / "fig6_acceleration.png",
        ylabel="acceleration a [m/s²]",
        title="Fig. 6 reproduced: piston acceleration",
        xlim=(0.0, 0.5),
    )
    plots.curves(
        accel,
        out / "fig6_acceleration_late.png",
        ylabel="acceleration a [m/s²]",
        title="Fig. 6 reproduced: acceleration after the transient (t > 0.1 s)",
        xlim=(0.1, T1),
        ylim=(-0.1, 0.1),
    )

    measured = paper.measured_summary()
    rows = []
    for label, r in runs.items():
        rows.append(
            {"quantity": "plateau velocity [mm/s]", "case": label,
             "paper": 1e3 * paper.REPORTED_PLATEAU, "paper_std": np.nan,
             "model": 1e3 * plateau[label]["v_plateau"]}
        )  # fmt: skip
        rows.append(
            {"quantity": "acceleration ripple after 0.1 s [m/s²]", "case": label,
             "paper": paper.REPORTED_RIPPLE, "paper_std": np.nan,
             "model": _ripple(r.trajectory)}
        )  # fmt: skip
        for i, (position, stats) in enumerate(measured.items()):
            upper, lower = paper.gate_pairs()[i]
            where = f"{position}, gates {1e3 * upper:.0f}-{1e3 * lower:.0f} mm"
            rows.append(
                {"quantity": f"gate time [s], {where}", "case": label,
                 "paper": stats["t_mean"], "paper_std": stats["t_std"],
                 "model": r.metrics[f"t_gate{i}"]}
            )  # fmt: skip
            rows.append(
                {"quantity": f"gate velocity [mm/s], {where}", "case": label,
                 "paper": 1e3 * stats["v_mean"], "paper_std": 1e3 * stats["v_std"],
                 "model": 1e3 * r.metrics[f"v_gate{i}"]}
            )  # fmt: skip
    table = pd.DataFrame(rows)
    table["model_minus_paper"] = table["model"] - table["paper"]
    table.to_csv(out / "comparison.csv", index=False)

    steady = steady_state(table1)
    summary = {
        "table1_steady_plateau_m_per_s": float(steady.v),
        "reported_plateau_m_per_s": paper.REPORTED_PLATEAU,
        "C_for_reported_plateau": c_fit,
        "m_for_reported_plateau_kg": m_fit,
        "gate_pairs_m": paper.gate_pairs(),
        "ode_plateau_relative_error": abs(
            plateau["Table 1 (C = 0.337e-6)"]["v_plateau"] / float(steady.v) - 1
        ),
        "plateau_metrics_t1_2s": plateau,
        "full_stroke_metrics": {label: r.metrics for label, r in runs.items()},
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out / "comparison.md").write_text(_markdown(table, summary))
    return summary


def _markdown(table: pd.DataFrame, summary: dict) -> str:
    v = summary["table1_steady_plateau_m_per_s"]
    lines = [
        "# The paper reproduced",
        "",
        f"Table 1 as printed gives a steady plateau of **{1e3 * v:.2f} mm/s** (exact steady "
        f"state; the ODE's v(2 s) differs from it by {summary['ode_plateau_relative_error']:.1e} "
        "relative), not the **61 mm/s** of the paper's Fig. 7. "
        f"A single parameter change reaches 61 mm/s: **C = {summary['C_for_reported_plateau']:.4g}"
        f" m³/(s·√Pa)** (printed 0.337e-6), or **m = {summary['m_for_reported_plateau_kg']:.1f}"
        " kg** (printed 82 kg).",
        "",
        "Gate positions (Tables 2-4 give only the first gate, 50 mm below the upper dead "
        "point; the others are assumptions, see `lugre_jax/experiments/paper.py`): "
        + ", ".join(f"{1e3 * a:.0f}-{1e3 * b:.0f} mm" for a, b in summary["gate_pairs_m"])
        + ". The paper's 300 mm stroke does not fit its V0 = 628.32e-6 m³ (V0/A2 = 200 mm).",
        "",
        "The model's velocity oscillation (the hydraulic mode, period ≈ 47 ms) decays within "
        "≈ 0.2 s; the sustained ≈ 0.05 m/s² ripple of the paper's Fig. 6 does not appear with "
        "Table 1 (the row below measures the decaying remainder after 0.1 s).",
        "",
        "| quantity | case | paper (mean) | paper (std, n=5) | model | model − paper |",
        "|---|---|---:|---:|---:|---:|",
    ]
    for row in table.itertuples():
        std = "" if np.isnan(row.paper_std) else f"{row.paper_std:.4g}"
        lines.append(
            f"| {row.quantity} | {row.case} | {row.paper:.4g} | {std} | {row.model:.4g} "
            f"| {row.model_minus_paper:+.3g} |"
        )
    return "\n".join(lines) + "\n"
