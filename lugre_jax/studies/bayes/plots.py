"""Figures of a Bayesian calibration (matplotlib, Agg backend): trace, pair and posterior
predictive plots."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def trace(draws: Mapping[str, np.ndarray], path: Path) -> Path:
    """Per quantity: each chain's draws against the iteration, and their histograms."""
    names = list(draws)
    fig, axes = plt.subplots(len(names), 2, figsize=(10, 2.2 * len(names)), squeeze=False)
    for row, name in enumerate(names):
        values = draws[name]
        for chain in range(values.shape[0]):
            axes[row, 0].plot(values[chain], lw=0.6, alpha=0.8, label=f"chain {chain}")
            axes[row, 1].hist(values[chain], bins=30, histtype="step", density=True)
        axes[row, 0].set_ylabel(name)
        axes[row, 1].set_xlabel(name)
    axes[-1, 0].set_xlabel("draw")
    axes[0, 0].set_title("trace")
    axes[0, 1].set_title("marginal per chain")
    return _save(fig, path)


def pair(draws: Mapping[str, np.ndarray], diverging: np.ndarray, path: Path) -> Path:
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
            else:
                ax.scatter(flat[xn][~bad], flat[yn][~bad], s=2, alpha=0.3, color="tab:blue")
                if bad.any():
                    ax.scatter(flat[xn][bad], flat[yn][bad], s=6, color="tab:red",
                               label="divergent")  # fmt: skip
            if i == k - 1:
                ax.set_xlabel(xn)
            if j == 0 and i > 0:
                ax.set_ylabel(yn)
    return _save(fig, path)


def predictive(observations, bands: Mapping[str, np.ndarray], path: Path) -> Path:
    """Per observed column: the measurements against the model's 90 % posterior band and
    the 90 % posterior predictive band (noise included), by observation (or by time for
    a trajectory)."""
    columns = observations.columns
    fig, axes = plt.subplots(len(columns), 1, figsize=(8, 2.8 * len(columns)), squeeze=False)
    model, band = bands["model"], bands["predictive"]
    for i, name in enumerate(columns):
        ax = axes[i, 0]
        rows = np.flatnonzero(observations.column == i)
        trajectory = np.isfinite(observations.time[rows]).all()
        x = observations.time[rows] if trajectory else np.arange(len(rows))
        order = np.argsort(x, kind="stable")
        x, rows = x[order], rows[order]
        ax.fill_between(x, band[0, rows], band[1, rows], color="tab:orange", alpha=0.25,
                        step=None if trajectory else "mid", label="90 % predictive")  # fmt: skip
        ax.fill_between(x, model[0, rows], model[2, rows], color="tab:blue", alpha=0.4,
                        step=None if trajectory else "mid", label="90 % model")  # fmt: skip
        ax.plot(x, model[1, rows], color="tab:blue", lw=1.0, label="model median")
        ax.plot(x, observations.value[rows], "k.", ms=5, label="measured")
        ax.set_ylabel(name)
        ax.set_xlabel("t [s]" if trajectory else "measurement")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[0, 0].set_title("posterior predictive against the measurements")
    return _save(fig, path)
