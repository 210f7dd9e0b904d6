"""What a sweep's members say about its outputs: statistics with 95 % intervals, the
probability of meeting a spec, which input's spread matters, and how the estimates move
as members are added.

- mean and sd: a percentile bootstrap (`REPLICATES` resamples of the members), every
  column at once, as a matrix product of the resamples' member counts with the values;
- quantiles p01 … p99: the distribution-free interval between two order statistics,
  from the Binomial(n, p) count of members below the quantile: its coverage is at least
  95 % for any distribution, where a bootstrap of a tail quantile under-covers (91-92 %
  for p95 of 500 normal members), and it costs one sort per column;
- a probability (the fraction of members inside a spec): Clopper-Pearson, which keeps its
  coverage at probabilities near 0 or 1, where a bootstrap interval collapses to a point.

A value is valid where it is finite; members without one are counted by status, never
silently dropped: a spec's probability is reported over the members with a value and,
as a lower bound, with the others counted as outside.
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Iterable, Mapping

import numpy as np

LEVEL = 0.95
REPLICATES = 1000
QUANTILES = {"p01": 0.01, "p05": 0.05, "p50": 0.50, "p95": 0.95, "p99": 0.99}
STATS = ("mean", "sd", *QUANTILES)
_BOOTSTRAP_FLOATS = 4_000_000  # member counts held at once (32 MB): replicates per batch


def _missing(valid: np.ndarray, status: np.ndarray | None) -> dict[str, int]:
    if status is None or valid.all():
        return {}
    return {str(k): int(v) for k, v in sorted(Counter(status[~valid].tolist()).items())}


def bootstrap_moments(values: np.ndarray, seed: int,
                       replicates: int = REPLICATES) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
    """(replicates, columns) bootstrap means and sds of `values` (members, columns; NaN
    where a member has no value), each resample drawn once for every column."""
    n, k = values.shape
    valid = np.isfinite(values)
    centre = np.array([np.mean(values[valid[:, j], j]) if valid[:, j].any() else 0.0
                       for j in range(k)])  # fmt: skip
    # Centred: the sd from sums of squares keeps its digits when |mean| ≫ sd.
    x = np.where(valid, values - centre, 0.0)
    mask = valid.astype(float)
    rng = np.random.default_rng(seed)
    means, sds = [], []
    batch = max(1, _BOOTSTRAP_FLOATS // max(n, 1))
    for start in range(0, replicates, batch):
        b = min(batch, replicates - start)
        draws = rng.integers(0, n, size=(b, n))
        counts = np.bincount((draws + n * np.arange(b)[:, None]).ravel(),
                             minlength=b * n).reshape(b, n).astype(float)  # fmt: skip
        count, s1, s2 = counts @ mask, counts @ x, counts @ x**2
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = s1 / count
            var = (s2 - count * mean**2) / (count - 1)
        means.append(mean + centre)
        sds.append(np.sqrt(np.maximum(var, 0.0)))
    return np.concatenate(means), np.concatenate(sds)


@functools.lru_cache(maxsize=256)
def _quantile_ranks(n: int, p: float, level: float = LEVEL) -> tuple[int, int]:
    """0-based ranks (lo, hi) of the distribution-free interval of the p-quantile q of n
    values: B, the count of values below q, is Binomial(n, p), and x₍ₗ₎ ≤ q ≤ x₍ᵤ₎ holds
    whenever l ≤ B < u."""
    from scipy.special import bdtr

    alpha = (1 - level) / 2
    spread = 10 * math.sqrt(n * p * (1 - p)) + 10  # the binomial's mass lies within
    m = np.arange(max(0, int(n * p - spread)), min(n, int(n * p + spread)) + 1)
    cdf = bdtr(m, n, p)  # P(B ≤ m)
    # l: the largest with P(B ≤ l - 1) ≤ alpha; u: the smallest with P(B ≤ u - 1) ≥ 1 - alpha.
    below = m[cdf <= alpha]
    lo = int(below[-1]) + 1 if below.size else 1
    above = m[cdf >= 1 - alpha]
    hi = int(above[0]) + 1 if above.size else n
    return min(max(lo, 1), n) - 1, min(max(hi, 1), n) - 1


def _percentile_interval(samples: np.ndarray) -> np.ndarray:
    """(2, columns): the 2.5 and 97.5 percentiles of each column's bootstrap replicates."""
    alpha = 100 * (1 - LEVEL) / 2
    return np.nanpercentile(samples, [alpha, 100 - alpha], axis=0)


def _normal_theory(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(2, columns) large-sample intervals of the mean (± z·sd/√n) and of the sd
    (± z·sd/√(2(n-1))): for `describe(replicates=0)`."""
    z = 1.959963984540054
    valid = np.isfinite(values)
    n = valid.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.nanmean(np.where(valid, values, np.nan), axis=0)
        sd = np.nanstd(np.where(valid, values, np.nan), axis=0, ddof=1)
        half_mean, half_sd = z * sd / np.sqrt(n), z * sd / np.sqrt(2 * (n - 1))
    return np.stack([mean - half_mean, mean + half_mean]), np.stack([sd - half_sd, sd + half_sd])


def describe(columns: Mapping[str, np.ndarray], status: np.ndarray | None = None,
             seed: int = 0, replicates: int = REPLICATES) -> dict[str, dict]:  # fmt: skip
    """Every statistic of `STATS` of each column, with its 95 % interval, the count of
    members with a value and those without one by status: {column: {"members",
    "missing", stat: {"value", "interval"}}}. `replicates = 0`: the mean's and sd's
    intervals from large-sample theory instead of the bootstrap."""
    names = list(columns)
    if not names:
        return {}
    values = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
    import warnings

    with warnings.catch_warnings():  # a column without values is reported as NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        if replicates:
            boot_mean, boot_sd = bootstrap_moments(values, seed, replicates)
            mean_iv, sd_iv = _percentile_interval(boot_mean), _percentile_interval(boot_sd)
        else:
            mean_iv, sd_iv = _normal_theory(values)
    out = {}
    for j, name in enumerate(names):
        valid = np.isfinite(values[:, j])
        x = np.sort(values[valid, j])
        n = len(x)
        entry: dict = {"members": n, "missing": _missing(valid, status)}
        if n < 2:
            out[name] = {**entry, **{s: {"value": math.nan, "interval": [math.nan, math.nan]}
                                     for s in STATS}}  # fmt: skip
            continue
        # fsum over the sorted values: the same digits whatever the CPU's SIMD loops.
        mean = math.fsum(x) / n
        sd = math.sqrt(math.fsum((x - mean) ** 2) / (n - 1))
        entry["mean"] = {"value": mean, "interval": mean_iv[:, j].tolist()}
        entry["sd"] = {"value": sd, "interval": sd_iv[:, j].tolist()}
        for stat, p in QUANTILES.items():
            entry[stat] = quantile(x, p)
        out[name] = entry
    return out


def quantile(values: np.ndarray, p: float) -> dict:
    """{"value", "interval"} of the p-quantile of the finite `values` (`describe`'s)."""
    x = np.sort(np.asarray(values, dtype=float)[np.isfinite(values)])
    if len(x) < 2:
        return {"value": math.nan, "interval": [math.nan, math.nan]}
    lo, hi = _quantile_ranks(len(x), p)
    return {"value": float(np.quantile(x, p)), "interval": [float(x[lo]), float(x[hi])]}


def clopper_pearson(k: int, n: int, level: float = LEVEL) -> list[float]:
    """The exact (conservative) interval of a binomial proportion k / n."""
    from scipy.special import betaincinv

    if n == 0:
        return [math.nan, math.nan]
    alpha = (1 - level) / 2
    lo = 0.0 if k == 0 else float(betaincinv(k, n - k + 1, alpha))
    hi = 1.0 if k == n else float(betaincinv(k + 1, n - k, 1 - alpha))
    return [lo, hi]


def probability(values: np.ndarray, low: float | None, high: float | None,
                status: np.ndarray | None = None) -> dict:  # fmt: skip
    """P(low ≤ value ≤ high) over the members with a value, with its interval; and, with
    the members without one counted as outside, its lower bound."""
    values = np.asarray(values, dtype=float)
    valid = np.isfinite(values)
    inside = valid.copy()
    if low is not None:
        inside &= values >= low
    if high is not None:
        inside &= values <= high
    n, k, total = int(valid.sum()), int(inside.sum()), len(values)
    return {
        "low": low,
        "high": high,
        "probability": k / n if n else math.nan,
        "interval": clopper_pearson(k, n),
        "members": n,
        "inside": k,
        "missing": _missing(valid, status),
        "probability_missing_as_outside": k / total if total else math.nan,
        "interval_missing_as_outside": clopper_pearson(k, total),
    }


def _ranks(x: np.ndarray) -> np.ndarray:
    ranks = np.empty(len(x))
    ranks[np.argsort(x, kind="stable")] = np.arange(len(x))
    return ranks


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's ρ of x and y over the members where both are finite."""
    keep = np.isfinite(x) & np.isfinite(y)
    if keep.sum() < 3:
        return math.nan
    rx, ry = _ranks(x[keep]), _ranks(y[keep])
    if rx.std() == 0 or ry.std() == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])


def importance(table, metric: str, varied: Iterable[str],
               derivative: Mapping[str, str] | None = None) -> list[dict]:  # fmt: skip
    """Which varied input's spread moves `metric`, most first: the rank correlation of the
    input with the metric over the members (meaningful with correlated inputs too, as an
    association), and, where its derivative column is given, the swing σ_θ·|∂y/∂θ| (the
    members' median): the metric's change, in its own unit, for one sd of the input."""
    y = table[metric].to_numpy(dtype=float)
    rows = []
    for name in varied:
        theta = table[name].to_numpy(dtype=float)
        sd = float(np.std(theta, ddof=1)) if len(theta) > 1 else math.nan
        row = {"param": name, "rank_correlation": rank_correlation(theta, y), "sd_param": sd}
        column = (derivative or {}).get(name)
        if column is not None and column in table:
            d = np.abs(table[column].to_numpy(dtype=float))
            d = d[np.isfinite(d)]
            row["swing_1sd"] = float(np.median(d) * row["sd_param"]) if d.size else math.nan
        rows.append(row)
    key = (lambda r: -abs(r["rank_correlation"]) if math.isfinite(r["rank_correlation"])
           else 0.0)  # fmt: skip
    return sorted(rows, key=key)


def stage_sizes(members: int, stages: Iterable[int] = ()) -> list[int]:
    """Member counts at which a convergence table is read: powers of 2 from 256, the sizes
    a sweep was extended from, and all members."""
    sizes = {members, *(s for s in stages if 0 < s <= members)}
    size = 256
    while size < members:
        sizes.add(size)
        size *= 2
    return sorted(sizes)


def convergence(table, metrics: Iterable[str], specs: Mapping[str, tuple],
                sizes: Iterable[int], seed: int = 0) -> dict:  # fmt: skip
    """The estimates on the first N members (by member id) for each N of `sizes`: mean,
    p05, p50 and p95 of each metric and each spec's probability, with intervals (the
    mean's from large-sample theory: a bootstrap at every size would cost more than the
    rest of the summary)."""
    member = table["member"].to_numpy()
    status = table["status"].to_numpy() if "status" in table else None
    out: dict = {"members": [], "metrics": {}, "spec": {}}
    for size in sizes:
        keep = member < size
        out["members"].append(int(keep.sum()))
        sub_status = None if status is None else status[keep]
        stats = describe({m: table[m].to_numpy(dtype=float)[keep] for m in metrics},
                         sub_status, seed, replicates=0)  # fmt: skip
        for m, entry in stats.items():
            for stat in ("mean", "p05", "p50", "p95"):
                out["metrics"].setdefault(m, {}).setdefault(stat, []).append(entry[stat])
        for m, (low, high) in specs.items():
            values = table[m].to_numpy(dtype=float)[keep]
            p = probability(values, low, high, sub_status)
            out["spec"].setdefault(m, []).append({"value": p["probability"],
                                                  "interval": p["interval"]})  # fmt: skip
    return out
