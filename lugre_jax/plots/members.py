"""Figures of single solves: a member's title, its signals against time, labelled
curves."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from . import figure


def member_title(member: int | str | None, values: Mapping[str, float],
                 status: str | None = None) -> str:  # fmt: skip
    """A member's figure title: 'member 893 (ok): m = 80 kg, E = 3000 bar', its parameters
    (those that differ from the others', in the unit people read) and its status."""
    from ..model.names import unit_for_people

    head = member if isinstance(member, str) else ("member" if member is None
                                                   else f"member {member}")  # fmt: skip
    head += f" ({status})" if status else ""
    shown = []
    for name, value in values.items():
        unit, factor = unit_for_people(name)
        shown.append(f"{name} = {float(value) * factor:.4g} {unit}".rstrip(" -"))
    return f"{head}: {', '.join(shown)}" if shown else head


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
    return figure.save(fig, path)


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
    return figure.save(fig, path)
