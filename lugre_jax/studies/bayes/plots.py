"""Figures of a Bayesian calibration (matplotlib, Agg backend): trace, pair and posterior
predictive plots, every axis with its unit (the caller gives the draws in the units it
names: `report.shown_units`)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.ticker import FuncFormatter, MaxNLocator  # noqa: E402

MAX_TICKS = 15  # measurements named on the predictive plot's axis; more: every k-th


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trace(draws: Mapping[str, np.ndarray], labels: Mapping[str, str], path: Path) -> Path:
    """Per quantity: each chain's draws against the iteration, and their histograms.
    `labels`: each quantity's axis label, with its unit."""
    names = list(draws)
    fig, axes = plt.subplots(len(names), 2, figsize=(10, 2.2 * len(names)), squeeze=False)
    for row, name in enumerate(names):
        values = draws[name]
        bins = np.histogram_bin_edges(values, bins=30)
        for chain in range(values.shape[0]):
            axes[row, 0].plot(values[chain], lw=0.6, alpha=0.8, label=f"chain {chain}")
            # Counts, not densities: every chain has as many draws, and a count has no unit.
            axes[row, 1].hist(values[chain], bins=bins, histtype="step")
        axes[row, 0].set_ylabel(labels[name])
        axes[row, 1].set_xlabel(labels[name])
        axes[row, 1].set_ylabel("draws per bin")
    axes[-1, 0].set_xlabel("draw")
    axes[0, 0].set_title("trace")
    axes[0, 1].set_title("marginal per chain")
    return _save(fig, path)


def pair(draws: Mapping[str, np.ndarray], diverging: np.ndarray, labels: Mapping[str, str],
         path: Path) -> Path:  # fmt: skip
    """Every pair of quantities as a scatter of the draws (divergent ones in red), the
    marginals on the diagonal."""
    names = list(draws)
    k = len(names)
    fig, axes = plt.subplots(k, k, figsize=(2.4 * k + 1, 2.4 * k + 1), squeeze=False)
    flat = {n: v.ravel() for n, v in draws.items()}
    bad = np.asarray(diverging).ravel()
    for i, yn in enumerate(names):
        for j, xn in enumerate(names):
            ax = axes[i, j]
            if j > i:
                ax.axis("off")
                continue
            if i == j:
                ax.hist(flat[xn], bins=40, color="tab:blue", alpha=0.7)
                ax.set_yticks([])  # a count against the row's quantity: no axis of its own
            else:
                ax.scatter(flat[xn][~bad], flat[yn][~bad], s=2, alpha=0.3, color="tab:blue")
                if bad.any():
                    ax.scatter(flat[xn][bad], flat[yn][bad], s=6, color="tab:red",
                               label="divergent")  # fmt: skip
            if i == k - 1:
                ax.set_xlabel(labels[xn])
            if j == 0 and i > 0:
                ax.set_ylabel(labels[yn])
    return _save(fig, path)


def predictive(observations, bands: Mapping[str, np.ndarray],
               shown: Mapping[str, tuple[str, float]], path: Path) -> Path:  # fmt: skip
    """Per observed column: the measurements against the model's 90 % posterior band and
    the 90 % posterior predictive band (noise included), by measurement (named on the
    axis) or by time for a trajectory. `shown`: each column's (unit, factor from SI)."""
    columns = observations.columns
    fig, axes = plt.subplots(len(columns), 1, figsize=(9.5, 2.8 * len(columns)), squeeze=False)
    model, band = bands["model"], bands["predictive"]
    labels = observations.labels or tuple(str(i + 1) for i in range(len(observations.value)))
    for i, name in enumerate(columns):
        ax = axes[i, 0]
        unit, factor = shown[name]
        rows = np.flatnonzero(observations.column == i)
        trajectory = np.isfinite(observations.time[rows]).all()
        x = observations.time[rows] if trajectory else np.arange(len(rows))
        order = np.argsort(x, kind="stable")
        x, rows = x[order], rows[order]
        step = None if trajectory else "mid"
        ax.fill_between(x, factor * band[0, rows], factor * band[1, rows], color="tab:orange",
                        alpha=0.25, step=step, label="90 % predictive")  # fmt: skip
        ax.fill_between(x, factor * model[0, rows], factor * model[2, rows], color="tab:blue",
                        alpha=0.4, step=step, label="90 % model")  # fmt: skip
        ax.plot(x, factor * model[1, rows], color="tab:blue", lw=1.0, label="model median",
                drawstyle="default" if trajectory else "steps-mid")  # as its band
        ax.plot(x, factor * observations.value[rows], "k.", ms=5, label="measured")
        ax.set_ylabel(f"{name} [{unit}]" if unit else name)
        if trajectory:
            ax.set_xlabel("t [s]")
        else:
            names = [labels[r] for r in rows]
            ax.xaxis.set_major_locator(MaxNLocator(nbins=min(len(rows), MAX_TICKS),
                                                   integer=True))  # fmt: skip
            ax.xaxis.set_major_formatter(FuncFormatter(
                lambda v, _, names=names: names[int(v)] if float(v).is_integer()
                and 0 <= v < len(names) else ""))  # fmt: skip
            ax.set_xlabel("measurement")
        ax.grid(alpha=0.3)
    # Beside the axes: inside, it would cover a band wherever it stood.
    axes[0, 0].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0),
                      borderaxespad=0)  # fmt: skip
    axes[0, 0].set_title("posterior predictive against the measurements")
    return _save(fig, path)
