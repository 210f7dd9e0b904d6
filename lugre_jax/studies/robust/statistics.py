"""The SAA's statistics of the members' values with their gradients, and the 95 %
intervals of the validation's estimates."""

from __future__ import annotations

import math

import numpy as np

from ...uq import summary as uq_summary


def _harrell_davis_weights(n: int, p: float) -> np.ndarray:
    from scipy.special import betainc

    a, b = p * (n + 1), (1 - p) * (n + 1)
    edges = betainc(a, b, np.arange(n + 1) / n)
    return np.diff(edges)


def statistic(y: np.ndarray, g: np.ndarray, stat: str) -> tuple[float, np.ndarray]:
    """`stat` of the members' values y (n,) and its gradient from their gradients g (n, k),
    over the members with a value."""
    ok = np.isfinite(y) & np.isfinite(g).all(axis=1)
    y, g = y[ok], g[ok]
    if len(y) < 2:
        return math.nan, np.full(g.shape[1], np.nan)
    mean, dmean = float(y.mean()), g.mean(axis=0)
    if stat == "mean":
        return mean, dmean
    sd = float(y.std(ddof=1))
    dsd = ((y - mean)[:, None] * (g - dmean)).sum(axis=0) / ((len(y) - 1) * sd) if sd else 0 * dmean
    if stat == "sd":
        return sd, dsd
    if stat == "mean+2sd":
        return mean + 2 * sd, dmean + 2 * dsd
    order = np.argsort(y, kind="stable")
    w = _harrell_davis_weights(len(y), int(stat[1:]) / 100)
    return float(w @ y[order]), w @ g[order]


def _sigmoid(x):
    return 0.5 * (1 + np.tanh(0.5 * x))


def smooth_probability(y, g, low, high, tau) -> tuple[float, np.ndarray]:
    """The smoothed share of members inside [low, high] and its gradient; members without
    a value count as outside."""
    ok = np.isfinite(y) & np.isfinite(g).all(axis=1)
    inside = np.zeros_like(y)
    slope = np.zeros_like(y)
    yv = y[ok]
    a = _sigmoid((yv - low) / tau) if low is not None else np.ones_like(yv)
    b = _sigmoid((high - yv) / tau) if high is not None else np.ones_like(yv)
    da = a * (1 - a) / tau if low is not None else np.zeros_like(yv)
    db = -b * (1 - b) / tau if high is not None else np.zeros_like(yv)
    inside[ok], slope[ok] = a * b, da * b + a * db
    grad = (slope[:, None] * np.where(np.isfinite(g), g, 0.0)).sum(axis=0) / len(y)
    return float(inside.mean()), grad


def estimate(values: np.ndarray, stat: str, seed: int) -> dict:
    """{"value", "interval"}: `stat` of the finite values with its 95 % interval (order
    statistics for quantiles, the bootstrap for the moments)."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if stat.startswith("p") and stat[1:].isdigit():
        return uq_summary.quantile(x, int(stat[1:]) / 100)
    if len(x) < 2:
        return {"value": math.nan, "interval": [math.nan, math.nan]}
    means, sds = uq_summary.bootstrap_moments(x[:, None], seed)
    replicates = {"mean": means, "sd": sds, "mean+2sd": means + 2 * sds}[stat][:, 0]
    value = {"mean": x.mean(), "sd": x.std(ddof=1),
             "mean+2sd": x.mean() + 2 * x.std(ddof=1)}[stat]  # fmt: skip
    lo, hi = np.nanpercentile(replicates, [2.5, 97.5])
    return {"value": float(value), "interval": [float(lo), float(hi)]}
