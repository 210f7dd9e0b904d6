"""The bench's figures: work against precision, and whole-process time against members."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt

from . import figure


def work_precision(solvers: dict, path: str | Path) -> Path:
    """The bench's work-precision figure: members/s against the worst (solid) and median
    (dotted) error of v(t1), per solver over its tolerances, defaults circled; with
    sensitivities, a second panel against the worst elasticity error. From the solvers
    section's `work_precision` rows (older results: its `rows`, one panel)."""
    wp = solvers.get("work_precision")
    if wp is None:
        return _work_precision_rows(solvers["rows"], path)
    kinds = [k for k in ("plain", "sensitivity") if any(r["kind"] == k for r in wp["rows"])]
    fig, axes = plt.subplots(1, len(kinds), figsize=(7.5 * len(kinds), 5), squeeze=False)
    for ax, kind in zip(axes[0], kinds, strict=True):
        lines: dict[str, list] = {}
        for row in wp["rows"]:
            if row["kind"] == kind:
                lines.setdefault(row["solver"], []).append(row)
        for solver, items in lines.items():
            items = sorted(items, key=lambda r: r["tol"])
            speed = [r["members_per_s"] for r in items]
            key = "err_max" if kind == "plain" else "elasticity_err_max"
            worst = [max(r[key], 1e-16) for r in items]
            (line,) = ax.plot(speed, worst, "o-", label=f"{solver} (worst)")
            if kind == "plain":
                ax.plot(speed, [max(r["err_median"], 1e-16) for r in items], ":x",
                        color=line.get_color(), label=f"{solver} (median)")  # fmt: skip
            for r, x, y in zip(items, speed, worst, strict=True):
                ax.annotate(f"{r['tol']:g}", (x, y), fontsize=6, xytext=(3, 3),
                            textcoords="offset points")  # fmt: skip
                if r["default"]:
                    ax.scatter([x], [y], s=160, facecolors="none", edgecolors="k", zorder=3)
        if kind == "plain":
            ax.axhline(wp["error_target"], color="grey", lw=0.8, ls="--")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("members/s (one process)")
        ax.set_ylabel("relative error of v(t1)" if kind == "plain"
                      else "worst elasticity error of v(t1)")  # fmt: skip
        ax.set_title(f"work-precision, {kind} (circled: defaults; labels: rtol = atol)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    return figure.save(fig, path)


def _work_precision_rows(rows, path: str | Path) -> Path:
    """Worst error against the tight reference vs members/s, one line per solver group."""
    fig, ax = plt.subplots(figsize=(7.5, 5))
    groups: dict[str, list] = {}
    for row in rows:
        groups.setdefault(row["group"], []).append(row)
    for group, items in groups.items():
        items = sorted(items, key=lambda r: r["members_per_s"])
        speed = [r["members_per_s"] for r in items]
        error = [max(r["err_vs_reference_max"], 1e-16) for r in items]
        ax.plot(speed, error, "o-", label=group)
    return _log_log(fig, ax, path, "members/s", "worst relative error of v(t1)",
                    "work-precision (same members, one run)")  # fmt: skip


def end_to_end(endtoend: dict, path: str | Path) -> Path:
    """Whole-process seconds against the number of members: the project and CVODES on 2
    processes, plain sweeps and sensitivity sweeps."""
    fig, ax = plt.subplots(figsize=(7.5, 5))
    for kind, marker in (("plain", "o"), ("sensitivity", "s")):
        rows = endtoend.get(kind) or []
        if not rows:
            continue
        n = [r["members"] for r in rows]
        ax.plot(n, [r["lugre_jax"]["seconds"] for r in rows], marker + "-", color="tab:blue",
                label=f"lugre-jax sweep, {kind}")  # fmt: skip
        ax.plot(n, [r["cvodes_2_processes"]["seconds"] for r in rows], marker + "--",
                color="tab:red", label=f"CVODES, 2 processes, {kind}")  # fmt: skip
    return _log_log(fig, ax, path, "members", "seconds, whole process (start to exit)",
                    "end to end, same members, one run")  # fmt: skip


def _log_log(fig, ax, path, xlabel: str, ylabel: str, title: str) -> Path:
    """The benchmark figures' common finish: log-log axes, labels, grid, legend, saved."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return figure.save(fig, path)
