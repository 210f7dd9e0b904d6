"""Figures (matplotlib, Agg backend: files only, no display needed)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def trajectory(traj: Mapping[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """Velocity, acceleration, pressure and friction force against time."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    t = traj["t"]
    panels = [
        ("v", "velocity v [m/s]", 1.0),
        ("a", "acceleration a [m/s²]", 1.0),
        ("p2", "rod-chamber pressure p2 [bar]", 1e-5),
        ("F", "friction force F [N]", 1.0),
    ]
    for ax, (key, label, factor) in zip(axes.flat, panels, strict=True):
        ax.plot(t, traj[key] * factor, lw=1.0)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]")
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def curves(
    series: Mapping[str, tuple[np.ndarray, np.ndarray]],
    path: str | Path,
    *,
    ylabel: str,
    title: str,
    hlines: Mapping[str, float] | None = None,
    xlim: tuple[float, float] | None = None,
    ylim: tuple[float, float] | None = None,
) -> Path:
    """One panel: labelled (t, y) curves, with optional labelled horizontal references."""
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, (t, y) in series.items():
        ax.plot(t, y, lw=1.1, label=label)
    for label, value in (hlines or {}).items():
        ax.axhline(value, ls="--", lw=0.9, color="k", alpha=0.6)
        ax.annotate(label, (ax.get_xlim()[1], value), ha="right", va="bottom", fontsize=8)
    ax.set_xlabel("time t [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if xlim:
        ax.set_xlim(*xlim)
    if ylim:
        ax.set_ylim(*ylim)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def scatter_against(
    table, x_names, y_name: str, path: str | Path, *, log_names=(), title: str = ""
) -> Path:
    """`y_name` against each of `x_names` (one panel each), e.g. v_plateau vs parameters."""
    k = len(x_names)
    cols = min(k, 3)
    rows = int(np.ceil(k / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax, name in zip(axes.flat, x_names, strict=False):
        ax.scatter(table[name], table[y_name], s=3, alpha=0.5)
        ax.set_xlabel(name)
        ax.set_ylabel(y_name)
        if name in log_names:
            ax.set_xscale("log")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[k:]:
        ax.set_visible(False)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def histogram(values, path: str | Path, *, xlabel: str, title: str = "") -> Path:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.hist(values, bins=60)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("members")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def sweep_figures(table, varied, out_dir: str | Path, *, log_names=(), sensitivity=None) -> list[Path]:
    """v_plateau against each varied parameter, and its distribution."""
    out_dir = Path(out_dir)
    ok = table[table["status"] == "ok"]
    paths = [
        scatter_against(ok, list(varied), "v_plateau", out_dir / "v_plateau_vs_params.png",
                        log_names=log_names, title=f"plateau velocity ({len(ok)} ok members)"),
        histogram(ok["v_plateau"], out_dir / "v_plateau_hist.png", xlabel="v_plateau [m/s]",
                  title="distribution of the plateau velocity"),
    ]  # fmt: skip
    return paths


def tornado(summary, path: str | Path, *, title: str) -> Path:
    """Horizontal bars of median elasticities with 10-90 % whiskers, largest on top."""
    frame = summary.iloc[::-1]
    fig, ax = plt.subplots(figsize=(7, 0.45 * len(frame) + 1.5))
    y = np.arange(len(frame))
    err = np.vstack([frame["median"] - frame["p10"], frame["p90"] - frame["median"]])
    ax.barh(y, frame["median"], xerr=err, color="tab:blue", alpha=0.8, capsize=3)
    ax.set_yticks(y, frame["param"])
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("elasticity (θ/y)·∂y/∂θ")
    ax.set_title(title)
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def sobol_bars(frame, path: str | Path, *, title: str) -> Path:
    """First-order and total Sobol indices per parameter, with confidence intervals."""
    fig, ax = plt.subplots(figsize=(7, 4))
    x = np.arange(len(frame))
    ax.bar(x - 0.2, frame["S1"], 0.4, yerr=frame["S1_conf"], label="first order S1", capsize=3)
    ax.bar(x + 0.2, frame["ST"], 0.4, yerr=frame["ST_conf"], label="total ST", capsize=3)
    if "DGSM_ST_bound" in frame:
        ax.scatter(x + 0.2, frame["DGSM_ST_bound"], marker="_", s=400, color="k",
                   label="DGSM bound on ST", zorder=3)  # fmt: skip
    ax.set_xticks(x, frame["param"])
    ax.set_ylabel("index")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="y")
    return _save(fig, path)


def gate_comparison(measured, model, gates, path: str | Path) -> Path:
    """Measured gate times (each run, and the mean) against the model's, per gate pair."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for i, times in enumerate(measured):
        ax.scatter(np.full(len(times), i), times, color="tab:gray", s=14,
                   label="measured runs" if i == 0 else None)  # fmt: skip
        ax.scatter(i, np.mean(times), color="k", marker="_", s=300,
                   label="measured mean" if i == 0 else None)  # fmt: skip
    ax.scatter(range(len(model)), model, color="tab:red", marker="x", s=60, label="model")
    ax.set_xticks(range(len(gates)), [f"{1e3 * a:.0f}-{1e3 * b:.0f} mm" for a, b in gates])
    ax.set_ylabel("travel time between the gates [s]")
    ax.set_title("calibration: gate times")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def work_precision(rows, path: str | Path) -> Path:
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


def throughput(rows, path: str | Path) -> Path:
    """End-to-end members/s against the number of members: the engine and CVODES."""
    fig, ax = plt.subplots(figsize=(7.5, 5))
    n = [r["members"] for r in rows]
    ax.plot(n, [r["engine"]["members_per_s"] for r in rows], "o-",
            label="lugre-jax sweep, 2 workers (start-up included)")  # fmt: skip
    ax.plot(n, [r["cvodes_2_processes"]["members_per_s"] for r in rows], "s-",
            label="CVODES rtol 1e-7, 2 processes (start-up included)")  # fmt: skip
    return _log_log(fig, ax, path, "members", "members/s",
                    "throughput against the number of members (same members, one run)")  # fmt: skip


def _log_log(fig, ax, path, xlabel: str, ylabel: str, title: str) -> Path:
    """The benchmark figures' common finish: log-log axes, labels, grid, legend, saved."""
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return _save(fig, path)
