"""Figures of the design studies: the iterates' convergence, a metric's distribution
at the start and at the design, a calibration's gate times."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from . import figure


def design_convergence(iterates, targets, path: str | Path, *, objective: str,
                       factor: float = 1.0) -> Path:  # fmt: skip
    """A design study's objective (`objective`: its label with its unit; the values SI,
    times `factor`) and each constraint's probability at every iterate."""
    fig, axes = figure.panels(1, 2, (10, 3.6))
    steps = np.arange(len(iterates))
    axes[0, 0].plot(steps, [it["objective"] * factor for it in iterates], "o-", ms=3)
    axes[0, 0].set_title(objective, fontsize=10)
    axes[0, 0].set_ylabel(objective, fontsize=8)
    for j, target in enumerate(targets):
        line = axes[0, 1].plot(steps, [it["constraints"][j]["probability"] for it in iterates],
                               "o-", ms=3, label=iterates[0]["constraints"][j]["metric"])[0]
        axes[0, 1].axhline(target, color=line.get_color(), ls="--", lw=1)
    axes[0, 1].set_title("P(constraint met) on the common members (dashed: target)",
                         fontsize=10)  # fmt: skip
    axes[0, 1].set_ylabel("probability [-]", fontsize=8)
    if targets:
        axes[0, 1].legend(fontsize=8)
    for ax in axes[0]:
        ax.set_xlabel("iteration [-]")
    return figure.finish(fig, axes, "design study: convergence", Path(path))


def before_after(start, design, path: str | Path, *, metric: str, low=None, high=None) -> Path:
    """The distribution of `metric` at the start and at the design, spec limits drawn, in
    the unit people read (the values and limits SI)."""
    from ..model.names import label, unit_for_people

    _, factor = unit_for_people(metric)
    start, design = (np.asarray(a, dtype=float) for a in (start, design))
    start, design = start[np.isfinite(start)] * factor, design[np.isfinite(design)] * factor
    fig, ax = plt.subplots(figsize=(7, 3.8))
    both = np.concatenate([start, design])
    bins = np.linspace(both.min(), both.max(), 60) if both.size else 10
    ax.hist(start, bins=bins, density=True, alpha=0.5, label=f"start ({len(start)} members)")
    ax.hist(design, bins=bins, density=True, alpha=0.5, label=f"design ({len(design)} members)")
    for bound in (low, high):
        if bound is not None:
            ax.axvline(bound * factor, color="tab:red", ls="--", lw=1.5)
    ax.set_xlabel(label(metric))
    shown = unit_for_people(metric)[0]
    ax.set_ylabel("density [-]" if shown in ("-", "") else f"density [1/({shown})]")
    ax.set_title(f"{metric}: start and design" + (" (dashed: spec)" if low or high else ""))
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return figure.save(fig, path)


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
    return figure.save(fig, path)
