"""Figures of a sweep's table and of its report: a metric against each varied parameter,
tornado, spec histograms, the estimates' convergence, Sobol indices, two sweeps'
distributions compared."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

from . import figure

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
    from ..model.names import label, unit_for_people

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
    return figure.save(fig, path, tight=False, fast=fast)


def sweep_figure(table, varied, path: str | Path, *, log_names=(), sensitivity=None) -> Path:
    """One figure of a sweep: v_plateau against each varied parameter (every member with
    a value; those without marked where they lie), its distribution, and, with
    sensitivities of v_plateau, the distribution of its elasticity to each parameter.
    Drawn from at most `SCATTER_POINTS` members per panel, rasterized: a figure of a
    million members costs what one of a few thousand does."""
    from ..solver.columns import elasticity_name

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
    from ..model.names import label, unit_for_people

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
    return figure.save(fig, path)


def overlaid_distributions(a, b, metrics, path: str | Path, *, labels: tuple[str, str]) -> Path:
    """Each metric's distribution in the tables `a` and `b` (members with a value),
    overlaid on common bins, a panel per metric, with each median drawn."""
    from ..model.names import label, unit_for_people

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
    from ..model.names import label, unit_for_people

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
    return figure.save(fig, path)


def convergence(conv: dict, path: str | Path, *, extended_from=()) -> Path:
    """Each estimate and its 95 % interval against the number of members; a dotted line
    where `--extend` added members to a sweep of `extended_from` members."""
    members = np.asarray(conv["members"], dtype=float)
    panels = [(f"{m} {stat}", series) for m, stats in conv["metrics"].items()
              for stat, series in stats.items()]  # fmt: skip
    panels += [(f"P({m} in spec)", series) for m, series in conv["spec"].items()]
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = figure.panels(rows, cols, (4.2 * cols, 2.8 * rows))
    from ..model.names import label, unit_for_people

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
        for k, size in enumerate(extended_from):
            ax.axvline(size, color="tab:red", ls=":", lw=1.2,
                       label="extended (--extend) from here" if k == 0 else None)  # fmt: skip
        ax.set_title(name, fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(panels):]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("members")
    if len(extended_from):
        axes.ravel()[0].legend(fontsize=7)
    title = "estimates and their 95 % intervals as members are added"
    if len(extended_from):
        title += f" (dotted: extended from {', '.join(f'{k:,}' for k in extended_from)})"
    return figure.finish(fig, axes, title, Path(path))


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
    return figure.save(fig, path)
