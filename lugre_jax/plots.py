"""Figures (matplotlib, Agg backend: files only, no display needed)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: str | Path, *, tight: bool = True, fast: bool = False) -> Path:
    """`fast`: for a figure on the path of every sweep, PNG compression level 1 (6 is the
    default: a file ~1.5× as large, written in a fraction of the time)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if tight:  # measures every label's extent: ~0.3 s for a figure of six panels
        fig.tight_layout()
    fig.savefig(path, dpi=120, pil_kwargs={"compress_level": 1} if fast else None)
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


SCATTER_POINTS = 4000  # at most this many members drawn per panel (a uniform sample)
# Members without a value of the metric drawn: a marker per status, at the foot of the panel.
_MISSING_COLORS = {"end_of_stroke": "tab:red", "max_steps": "tab:orange",
                   "nonfinite": "tab:purple", "solver_failed": "k"}  # fmt: skip


def _sample(frame, count: int = SCATTER_POINTS):
    return frame.sample(count, random_state=0) if len(frame) > count else frame


def _log_x(ax) -> None:
    ax.set_xscale("log")
    # Decades only: a log axis's minor ticks are most of the time to draw it.
    ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())


def _metric_panels(flat, table, metric: str, varied, log_names=()) -> int:
    """`metric` against each varied parameter, then its histogram, on the axes `flat`,
    in the units people read (`names.label`). The members without a value are marked
    where they lie along each parameter (a cross per status at the panel's foot); returns
    the number of panels drawn."""
    from .model.names import label, unit_for_people

    _, factor = unit_for_people(metric)
    values = table[metric].to_numpy(dtype=float)
    valid = np.isfinite(values)
    shown = _sample(table[valid])
    missing = _sample(table[~valid])
    for ax, name in zip(flat, varied, strict=False):
        _, x_factor = unit_for_people(name)
        ax.scatter(shown[name] * x_factor, shown[metric] * factor, s=2, alpha=0.5,
                   rasterized=True)  # fmt: skip
        for status, group in missing.groupby("status", sort=True):
            count = int((table["status"][~valid] == status).sum())
            ax.scatter(group[name] * x_factor, np.full(len(group), 0.02), marker="x", s=12,
                       color=_MISSING_COLORS.get(str(status), "k"), clip_on=False,
                       transform=ax.get_xaxis_transform(), rasterized=True,
                       label=f"no {metric}: {status} ({count:,})")  # fmt: skip
        if len(missing):
            ax.legend(fontsize=7, loc="upper left")
        if not len(shown) and len(table):  # the markers alone do not scale the axis
            x = table[name].to_numpy(dtype=float) * x_factor
            ax.set_xlim(np.nanmin(x), np.nanmax(x) if np.nanmax(x) > np.nanmin(x) else None)
        ax.set_xlabel(label(name))
        ax.set_ylabel(label(metric))
        if name in log_names:
            _log_x(ax)
    ax = flat[len(varied)]
    shown_values = values[valid] * factor
    # Values equal but for rounding (v_plateau across t_open) leave 60 bins no width.
    spread = len(shown_values) and np.ptp(shown_values) > 1e-9 * np.abs(shown_values).max()
    ax.hist(shown_values, bins=60 if spread else 1)
    ax.set_xlabel(label(metric))
    ax.set_ylabel("members")
    return len(varied) + 1


def _grid(panels: int, width: float = 4.2, height: float = 3.3):
    cols = min(panels, 3)
    rows = -(-panels // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(width * cols, height * rows), squeeze=False)
    return fig, list(axes.flat), rows


def _counted_title(table, metric: str) -> str:
    """'v_plateau of 236 of 256 members (without: end_of_stroke 20)'."""
    values = table[metric].to_numpy(dtype=float)
    valid = np.isfinite(values)
    without = table["status"][~valid].value_counts().sort_index()
    text = f"{metric} of {int(valid.sum()):,} of {len(table):,} members"
    if len(without):
        text += " (without: " + ", ".join(f"{k} {v:,}" for k, v in without.items()) + ")"
    return text


def _finish_grid(fig, flat, panels: int, rows: int, title: str, path, *, fast: bool):
    for ax in flat:
        ax.grid(alpha=0.3)
    for ax in flat[panels:]:
        ax.set_visible(False)
    fig.suptitle(title)
    # Fixed margins, not tight_layout: the sweep's figure is on the path of every sweep.
    fig.subplots_adjust(left=0.08, right=0.98, bottom=0.1 if rows > 1 else 0.17,
                        top=0.9 if rows > 1 else 0.82, wspace=0.32, hspace=0.42)  # fmt: skip
    return _save(fig, path, tight=False, fast=fast)


def sweep_figure(table, varied, path: str | Path, *, log_names=(), sensitivity=None) -> Path:
    """One figure of a sweep: v_plateau against each varied parameter (every member with
    a value; those without marked where they lie), its distribution, and, with
    sensitivities of v_plateau, the distribution of its elasticity to each parameter.
    Drawn from at most `SCATTER_POINTS` members per panel, rasterized: a figure of a
    million members costs what one of a few thousand does."""
    from .solver.columns import elasticity_name

    wrt = []
    if sensitivity is not None and "v_plateau" in sensitivity.metrics:
        wrt = [p for p in sensitivity.wrt if elasticity_name("v_plateau", p) in table]
    fig, flat, rows = _grid(len(varied) + 1 + (1 if wrt else 0))
    panels = _metric_panels(flat, table, "v_plateau", varied, log_names)
    if wrt:
        ax = flat[panels]
        data = [table[elasticity_name("v_plateau", p)].to_numpy(dtype=float) for p in wrt]
        ax.boxplot([d[np.isfinite(d)] for d in data], orientation="horizontal", showfliers=False)
        ax.set_yticks(range(1, len(wrt) + 1), wrt)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_xlabel("elasticity of v_plateau (θ/v)·∂v/∂θ [-]")
        panels += 1
    return _finish_grid(fig, flat, panels, rows, _counted_title(table, "v_plateau"), path,
                        fast=True)  # fmt: skip


def metric_figure(table, metric: str, varied, path: str | Path, *, log_names=()) -> Path:
    """`metric` against each varied parameter and its distribution (`sweep_figure`'s
    panels, for any metric), with the count of members with and without a value."""
    fig, flat, rows = _grid(len(varied) + 1)
    panels = _metric_panels(flat, table, metric, varied, log_names)
    return _finish_grid(fig, flat, panels, rows, _counted_title(table, metric), path,
                        fast=False)  # fmt: skip


def tornado(rows, path: str | Path, *, metric: str, centre: float, title: str) -> Path:
    """A tornado in the metric's unit: for each parameter, a bar from the metric's value
    at the parameter's low end to that at its high end (`rows`: "param", "low", "high",
    in SI), about `centre`; the widest on top."""
    from .model.names import label, unit_for_people

    _, factor = unit_for_people(metric)
    frame = rows.iloc[::-1]
    fig, ax = plt.subplots(figsize=(7, 0.45 * len(frame) + 1.6))
    y = np.arange(len(frame))
    low, high = frame["low"].to_numpy() * factor, frame["high"].to_numpy() * factor
    left = np.minimum(low, high)
    ax.barh(y, np.abs(high - low), left=left, color=np.where(high >= low, "tab:blue", "tab:red"),
            alpha=0.8)  # fmt: skip
    ax.set_yticks(y, frame["param"])
    ax.axvline(centre * factor, color="k", lw=0.8)
    ax.margins(x=0.08)
    ax.set_xlabel(label(metric))
    ax.set_title(f"{title}\n(blue: rises with the parameter; red: falls)", fontsize=9)
    ax.grid(alpha=0.3, axis="x")
    return _save(fig, path)


def overlaid_distributions(a, b, metrics, path: str | Path, *, labels: tuple[str, str]) -> Path:
    """Each metric's distribution in the tables `a` and `b` (members with a value),
    overlaid on common bins, a panel per metric, with each median drawn."""
    from .model.names import label, unit_for_people

    fig, flat, rows = _grid(len(metrics), height=3.0)
    for ax, metric in zip(flat, metrics, strict=False):
        _, factor = unit_for_people(metric)
        va, vb = (_finite(t[metric]) * factor for t in (a, b))
        both = np.concatenate([va, vb])
        bins = np.linspace(both.min(), both.max(), 40) if both.size and np.ptp(both) else 10
        for values, name, color in ((va, labels[0], "tab:blue"), (vb, labels[1], "tab:orange")):
            if values.size:
                ax.hist(values, bins=bins, density=True, alpha=0.5, color=color,
                        label=f"{name} ({values.size:,})")  # fmt: skip
                ax.axvline(np.median(values), color=color, lw=1.2)
        ax.set_xlabel(label(metric))
        ax.set_ylabel("density")
        ax.legend(fontsize=7)
    title = f"A = {labels[0]}, B = {labels[1]}: distributions (lines: medians)"
    return _finish_grid(fig, flat, len(metrics), rows, title, path, fast=False)


def _finite(values) -> np.ndarray:
    values = np.asarray(values, dtype=float)
    return values[np.isfinite(values)]


def spec_histogram(values, low, high, path: str | Path, *, metric: str,
                   probability: dict) -> Path:  # fmt: skip
    """The members' distribution of `metric` with the spec limits drawn and the share
    inside (with its interval) in the title, in the unit people read."""
    from .model.names import label, unit_for_people

    _, factor = unit_for_people(metric)
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)] * factor
    low = None if low is None else low * factor
    high = None if high is None else high * factor
    fig, ax = plt.subplots(figsize=(7, 3.8))
    ax.hist(values, bins=min(80, max(10, int(np.sqrt(len(values))))), color="tab:blue",
            alpha=0.75)  # fmt: skip
    for bound, name in ((low, "low"), (high, "high")):
        if bound is not None:
            ax.axvline(bound, color="tab:red", lw=1.6, ls="--", label=f"spec {name} {bound:g}")
    lo, hi = probability["interval"]
    ax.set_title(f"P({metric} in spec) = {probability['probability']:.3f} "
                 f"[{lo:.3f}, {hi:.3f}] over {probability['members']} members")  # fmt: skip
    ax.set_xlabel(label(metric))
    ax.set_ylabel("members")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def convergence(conv: dict, path: str | Path) -> Path:
    """Each estimate and its 95 % interval against the number of members."""
    members = np.asarray(conv["members"], dtype=float)
    panels = [(f"{m} {stat}", series) for m, stats in conv["metrics"].items()
              for stat, series in stats.items()]  # fmt: skip
    panels += [(f"P({m} in spec)", series) for m, series in conv["spec"].items()]
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = _panels(rows, cols, (4.2 * cols, 2.8 * rows))
    from .model.names import label, unit_for_people

    for ax, (name, series) in zip(axes.ravel(), panels, strict=False):
        metric = name.split()[0]
        probability = metric.startswith("P(")
        _, factor = ("-", 1.0) if probability else unit_for_people(metric)
        ax.set_ylabel("probability [-]" if probability else label(metric), fontsize=8)
        value = np.array([np.nan if e["value"] is None else e["value"] for e in series])
        lo = np.array([np.nan if e["interval"][0] is None else e["interval"][0] for e in series])
        hi = np.array([np.nan if e["interval"][1] is None else e["interval"][1] for e in series])
        value, lo, hi = value * factor, lo * factor, hi * factor
        ax.fill_between(members, lo, hi, color="tab:blue", alpha=0.25, lw=0)
        ax.plot(members, value, "o-", color="tab:blue", ms=3)
        ax.set_xscale("log", base=2)
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("members")
    return _finish(fig, axes, "estimates and their 95 % intervals as members are added",
                   Path(path))  # fmt: skip


def design_convergence(iterates, targets, path: str | Path, *, objective: str) -> Path:
    """A design study's objective and each constraint's probability at every iterate."""
    fig, axes = _panels(1, 2, (10, 3.6))
    steps = np.arange(len(iterates))
    axes[0, 0].plot(steps, [it["objective"] for it in iterates], "o-", ms=3)
    axes[0, 0].set_title(objective, fontsize=10)
    for j, target in enumerate(targets):
        line = axes[0, 1].plot(steps, [it["constraints"][j]["probability"] for it in iterates],
                               "o-", ms=3, label=iterates[0]["constraints"][j]["metric"])[0]
        axes[0, 1].axhline(target, color=line.get_color(), ls="--", lw=1)
    axes[0, 1].set_title("P(constraint met) on the common members (dashed: target)",
                         fontsize=10)  # fmt: skip
    if targets:
        axes[0, 1].legend(fontsize=8)
    for ax in axes[0]:
        ax.set_xlabel("iteration")
    return _finish(fig, axes, "design study: convergence", Path(path))


def before_after(start, design, path: str | Path, *, metric: str, low=None, high=None) -> Path:
    """The distribution of `metric` at the start and at the design, spec limits drawn."""
    start, design = (np.asarray(a, dtype=float) for a in (start, design))
    start, design = start[np.isfinite(start)], design[np.isfinite(design)]
    fig, ax = plt.subplots(figsize=(7, 3.8))
    both = np.concatenate([start, design])
    bins = np.linspace(both.min(), both.max(), 60) if both.size else 10
    ax.hist(start, bins=bins, density=True, alpha=0.5, label=f"start ({len(start)} members)")
    ax.hist(design, bins=bins, density=True, alpha=0.5, label=f"design ({len(design)} members)")
    for bound in (low, high):
        if bound is not None:
            ax.axvline(bound, color="tab:red", ls="--", lw=1.5)
    ax.set_xlabel(metric)
    ax.set_ylabel("density")
    ax.set_title(f"{metric}: start and design" + (" (dashed: spec)" if low or high else ""))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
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
    return _save(fig, path)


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
    return _save(fig, path)


# --- the classic LuGre experiments (`experiments/classic.py`) ----------------------------


def _panels(rows: int, cols: int, size: tuple[float, float]):
    fig, axes = plt.subplots(rows, cols, figsize=size, squeeze=False)
    return fig, axes


def _finish(fig, axes, title: str, path: Path) -> Path:
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)


def stick_slip(traj, summary, path: Path, *, fs: float, fc: float, title: str) -> Path:
    """Stick-slip: positions, velocity with the slip onsets, spring and friction forces."""
    fig, axes = _panels(3, 1, (9, 8))
    t = traj["t"]
    ax = axes[0, 0]
    ax.plot(t, traj["x_spring"], "--", lw=1, label="spring end")
    ax.plot(t, traj["x"], lw=1.2, label="mass x")
    ax.set_ylabel("position [m]")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.plot(t, traj["v"], lw=1.2)
    for onset in summary["slip_onsets_s"]:
        ax.axvline(onset, color="k", lw=0.6, alpha=0.4)
    ax.set_ylabel("velocity v [m/s]")
    ax = axes[2, 0]
    ax.plot(t, traj["F_applied"], lw=1, label="spring force")
    ax.plot(t, traj["F"], lw=1.2, label="friction force F")
    ax.axhline(fs, ls=":", color="k", lw=0.8, label="Fs, Fc")
    ax.axhline(fc, ls=":", color="k", lw=0.8)
    ax.set_ylabel("force [N]")
    ax.set_xlabel("time t [s]")
    ax.legend(fontsize=8, loc="lower right")
    return _finish(fig, axes, title, path)


def presliding(traj, summary, path: Path, *, title: str) -> Path:
    """Presliding: the force profile and displacement, and the hysteresis loop."""
    fig, axes = _panels(1, 2, (12, 4.8))
    t, x_um = traj["t"], traj["x"] * 1e6
    ax = axes[0, 0]
    ax.plot(t, x_um, lw=1.2, color="C0")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("displacement x [µm]", color="C0")
    twin = ax.twinx()
    twin.plot(t, traj["F_applied"], lw=1, color="C1")
    twin.set_ylabel("applied force [N]", color="C1")
    ax.set_title("force profile and displacement")
    ax = axes[0, 1]
    ax.plot(traj["F_applied"], x_um, lw=1.2)
    ax.plot(traj["F_applied"][0], x_um[0], "ko", ms=4, label="start")
    ax.set_xlabel("applied force [N]")
    ax.set_ylabel("displacement x [µm]")
    ax.set_title(f"hysteresis: max |x| = {summary['max_abs_x_m'] * 1e6:.1f} µm, "
                 f"max |v| = {summary['max_abs_v_m_s']:.1e} m/s")  # fmt: skip
    ax.legend(fontsize=8)
    return _finish(fig, axes, title, path)


def frictional_lag(loops, summary, steady_v, steady_f, path: Path, *, title: str) -> Path:
    """Frictional lag: friction against velocity, one loop per ω, and the steady curve."""
    fig, axes = _panels(1, 1, (8, 5.5))
    ax = axes[0, 0]
    ax.plot(steady_v * 1e3, steady_f, "k--", lw=1, label="steady state g(v) + σ2·v")
    for omega, width in zip(summary["omegas_rad_s"], summary["max_force_gap_N"], strict=True):
        loop = loops[omega]
        ax.plot(loop["v_prescribed"] * 1e3, loop["F"], lw=1.3,
                label=f"ω = {omega:g} rad/s (max gap {width:.3f} N)")  # fmt: skip
    ax.set_xlabel("velocity v [mm/s]")
    ax.set_ylabel("friction force F [N]")
    ax.legend(fontsize=8)
    return _finish(fig, axes, title, path)


def breakaway(runs, summary, path: Path, *, title: str) -> Path:
    """Break-away: friction against the rising applied force, and the break-away force
    against the force rate."""
    fig, axes = _panels(1, 2, (12, 4.8))
    ax = axes[0, 0]
    rates = summary["rates_N_s"]
    for r in rates[:: max(1, len(rates) // 5)]:
        traj = runs[r]
        ax.plot(traj["F_applied"], traj["F"], lw=1.1, label=f"r = {r:.3g} N/s")
    ax.set_xlabel("applied force r·t [N]")
    ax.set_ylabel("friction force F [N]")
    ax.set_title("friction force while the applied force rises")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.semilogx(rates, summary["breakaway_force_N"], "o-", label="break-away force (peak F)")
    ax.semilogx(rates, summary["applied_force_at_breakaway_N"], "s--", ms=4,
                label="applied force at that instant")  # fmt: skip
    ax.axhline(summary["Fs_N"], ls=":", color="k", lw=0.8)
    ax.axhline(summary["Fc_N"], ls=":", color="k", lw=0.8)
    ax.annotate("Fs", (rates[0], summary["Fs_N"]), va="bottom", fontsize=8)
    ax.annotate("Fc", (rates[0], summary["Fc_N"]), va="bottom", fontsize=8)
    ax.set_xlabel("rate of the applied force r [N/s]")
    ax.set_ylabel("force [N]")
    ax.set_title("break-away force against the force rate")
    ax.legend(fontsize=8)
    return _finish(fig, axes, title, path)
