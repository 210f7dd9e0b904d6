"""`lugre-jax compare`: the paper's cylinder with each friction model, side by side."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from .. import plots
from ..model import friction
from ..model.params import Params
from ..model.steady import steady_state
from ..paths import check_output_dir
from ..solver.member import simulate


def compare(out_dir: str | Path, params: Params | None = None, t1: float = 2.0) -> pd.DataFrame:
    """Simulate `params` (Table 1) with every friction model; write curves and a table
    (`PathError` first where `out_dir` cannot be written)."""
    out = check_output_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    params = Params() if params is None else params
    runs = {name: simulate(params, t1=t1, friction=name) for name in friction.MODELS}
    rows = []
    for name, run in runs.items():
        m = run.metrics
        rows.append(
            {
                "friction": name,
                "v_plateau": m["v_plateau"],
                "v_steady_exact": float(steady_state(params, friction=name).v),
                "v_peak": m["v_peak"],
                "t_peak": m["t_peak"],
                "overshoot": m["v_peak"] / m["v_plateau"] - 1,
                "t_settle": m["t_settle"],
                "F_plateau": m["F_plateau"],
                "num_steps": m["num_steps"],
                "status": m["status"],
            }
        )
    table = pd.DataFrame(rows)
    table.to_csv(out / "compare.csv", index=False)
    for key, label, fname in (
        ("v", "velocity v [m/s]", "velocity.png"),
        ("F", "friction force F [N]", "friction.png"),
    ):
        series = {n: (r.trajectory["t"], r.trajectory[key]) for n, r in runs.items()}
        plots.curves(
            series,
            out / fname,
            ylabel=label,
            xlim=(0.0, 0.4),
            title=f"friction models on the paper's cylinder: {key}",
        )
    lines = [
        "# Friction models compared (Table 1 parameters)",
        "",
        "| " + " | ".join(table.columns) + " |",
        "|" + "---|" * len(table.columns),
    ]
    for row in table.itertuples(index=False):
        lines.append(
            "| " + " | ".join(f"{v:.5g}" if isinstance(v, float) else str(v) for v in row) + " |"
        )
    lines += ["", "![velocity](velocity.png)", "", "![friction](friction.png)", ""]
    (out / "compare.md").write_text("\n".join(lines))
    return table
