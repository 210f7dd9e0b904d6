"""`lugre-jax compare-sweeps DIR_A DIR_B --out DIR`: two finished sweeps of the same
varied parameters side by side: each shared metric's distributions overlaid, the shift of
its median and quantiles (B − A) with 95 % intervals, and the elasticities side by side.

The intervals are a percentile bootstrap of the difference (`REPLICATES` resamples). Two
sweeps of the same members (two configs of one design: the same ids and varied values)
are resampled as pairs, member by member, which removes the spread the members share;
other sweeps are resampled each on its own, as two independent samples. Statistics are
over the members with a value, as in the report.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from .. import plots
from ..errors import InputError
from ..model.names import ALL_NAMES, is_metric, unit_for_people
from ..paths import check_output_dir
from ..sweep.results import load
from ..uq.summary import quantile
from .report import markdown_table, missing_text, number

REPLICATES = 1000
QUANTILES = {"p05": 0.05, "p50": 0.50, "p95": 0.95}


class CompareError(InputError):
    """Two sweeps that cannot be compared (one line, exit 2 in the CLI)."""


def shift(a: np.ndarray, b: np.ndarray, q: float, *, paired: bool = False,
          seed: int = 0) -> dict:
    """The q-quantile of b minus that of a (over their finite values), with its 95 %
    bootstrap interval: {"value", "interval": [lo, hi]}. `paired`: a[i] and b[i] are the
    same member, resampled together."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    value = _quantile_difference(a[None], b[None], q)[0]
    if not np.isfinite(value):
        return {"value": np.nan, "interval": [np.nan, np.nan]}
    rng = np.random.default_rng(seed)
    draw_a = rng.integers(0, len(a), (REPLICATES, len(a)))
    draw_b = draw_a if paired else rng.integers(0, len(b), (REPLICATES, len(b)))
    lo, hi = np.nanpercentile(_quantile_difference(a[draw_a], b[draw_b], q), [2.5, 97.5])
    return {"value": float(value), "interval": [float(lo), float(hi)]}


def _quantile_difference(a: np.ndarray, b: np.ndarray, q: float) -> np.ndarray:
    """Per row: the q-quantile of b's finite values minus a's (NaN where either has < 2)."""
    import warnings

    with warnings.catch_warnings():  # a resample without values is NaN, and left out
        warnings.simplefilter("ignore", RuntimeWarning)
        out = np.nanquantile(b, q, axis=1) - np.nanquantile(a, q, axis=1)
    few = (np.isfinite(a).sum(axis=1) < 2) | (np.isfinite(b).sum(axis=1) < 2)
    return np.where(few, np.nan, out)


def same_members(a: pd.DataFrame, b: pd.DataFrame, varied) -> bool:
    """Whether the two tables hold the same members (ids and varied values), row by row."""
    columns = ["member", *varied]
    return len(a) == len(b) and all(c in a and c in b for c in columns) and all(
        np.array_equal(a[c].to_numpy(), b[c].to_numpy()) for c in columns)  # fmt: skip


def _varied(table: pd.DataFrame) -> list[str]:
    return [c for c in table.columns if c in ALL_NAMES]


def _differences(a: dict, b: dict, prefix: str = "") -> list[str]:
    """'base.m0: 3 → 13' for every config value that differs (but how it was executed)."""
    out = []
    for key in sorted(set(a) | set(b)):
        if prefix == "" and key == "execution":
            continue
        va, vb = a.get(key), b.get(key)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differences(va, vb, f"{prefix}{key}.")
        elif va != vb:
            out.append(f"{prefix}{key}: {va} → {vb}")
    return out


def _metric_rows(a: pd.DataFrame, b: pd.DataFrame, metrics, paired: bool) -> pd.DataFrame:
    rows = []
    for metric in metrics:
        shown, factor = unit_for_people(metric)
        va, vb = a[metric].to_numpy(dtype=float), b[metric].to_numpy(dtype=float)
        row = {"metric": metric, "unit": shown,
               "members A": int(np.isfinite(va).sum()), "members B": int(np.isfinite(vb).sum()),
               "without value A": missing_text(_without(a, metric)),
               "without value B": missing_text(_without(b, metric))}  # fmt: skip
        for stat, q in QUANTILES.items():
            d = shift(va, vb, q, paired=paired)
            row[f"{stat} A"] = float(np.nanquantile(va, q)) * factor if row["members A"] else np.nan
            row[f"{stat} B"] = float(np.nanquantile(vb, q)) * factor if row["members B"] else np.nan
            row[f"shift {stat}"] = d["value"] * factor
            row[f"shift {stat} interval"] = [x * factor for x in d["interval"]]
        if paired:  # how far the median member moved: tighter than the medians' shift
            moved = quantile(vb - va, 0.5)
            row["member shift p50"] = moved["value"] * factor
            row["member shift p50 interval"] = [x * factor for x in moved["interval"]]
        rows.append(row)
    return pd.DataFrame(rows)


def _without(table: pd.DataFrame, metric: str) -> dict:
    valid = np.isfinite(table[metric].to_numpy(dtype=float))
    return {str(k): int(v) for k, v in table["status"][~valid].value_counts().sort_index().items()}


def _interval(value: float, interval) -> str:
    return f"{number(value)} [{number(interval[0])}, {number(interval[1])}]"


def _elasticities(a: pd.DataFrame, b: pd.DataFrame) -> pd.DataFrame:
    shared = sorted(c for c in set(a.columns) & set(b.columns) if c.startswith("e_"))
    rows = []
    for column in shared:
        ea, eb = (t[column].to_numpy(dtype=float) for t in (a, b))
        ea, eb = ea[np.isfinite(ea)], eb[np.isfinite(eb)]
        med_a = float(np.median(ea)) if len(ea) else np.nan
        med_b = float(np.median(eb)) if len(eb) else np.nan
        rows.append({"elasticity": column, "median A": med_a, "median B": med_b,
                     "B − A": med_b - med_a})  # fmt: skip
    return pd.DataFrame(rows, columns=["elasticity", "median A", "median B", "B − A"])


def compare_sweeps(dir_a: str | Path, dir_b: str | Path, out: str | Path) -> Path:
    """Compare the finished sweeps in `dir_a` and `dir_b` into `out` (compare.md,
    compare.csv, elasticities.csv, distributions.png); return the Markdown's path.

    **Raises:** `CompareError` where they do not vary the same parameters or share no
    metric; `NotASweep` where either holds no finished sweep; `PathError` where `out`
    cannot be written, before anything is read."""
    out = check_output_dir(out, "comparison's directory")
    a, b = load(dir_a), load(dir_b)
    varied_a, varied_b = _varied(a), _varied(b)
    if set(varied_a) != set(varied_b):
        raise CompareError(f"{dir_a} varies {', '.join(varied_a) or 'nothing'} and {dir_b} "
                           f"{', '.join(varied_b) or 'nothing'}: compare-sweeps compares two "
                           "sweeps of the same varied parameters")  # fmt: skip
    metrics = [c for c in a.columns if c in b.columns and c != "settled" and is_metric(c)
               and (np.isfinite(a[c].to_numpy(float)).any()
                    or np.isfinite(b[c].to_numpy(float)).any())]  # fmt: skip
    if not metrics:
        raise CompareError(f"{dir_a} and {dir_b} share no metric with a value")
    out.mkdir(parents=True, exist_ok=True)
    paired = same_members(a, b, varied_a)
    rows = _metric_rows(a, b, metrics, paired)
    rows.to_csv(out / "compare.csv", index=False)
    shown = rows[["metric", "unit", "members A", "members B", "without value A",
                  "without value B", "p50 A", "p50 B"]].copy()  # fmt: skip
    for stat in [*(f"shift {q}" for q in QUANTILES), *(["member shift p50"] if paired else [])]:
        pairs = zip(rows[stat], rows[f"{stat} interval"], strict=True)
        shown[f"{stat} [95 %]"] = [_interval(v, iv) for v, iv in pairs]
    png = plots.overlaid_distributions(a, b, metrics, out / "distributions.png",
                                       labels=(str(dir_a), str(dir_b)))  # fmt: skip
    differences = _differences(a.attrs["config"], b.attrs["config"])
    lines = [f"# Two sweeps compared: A = {dir_a}, B = {dir_b}", "",
             f"A: {len(a):,} members, B: {len(b):,}; both vary {', '.join(varied_a)}. "
             "B differs from A in: " + ("; ".join(differences) or "nothing in its config")
             + ".", "",
             "## Shifts (B − A) of each metric's quantiles", "",
             "Over the members with a value of each; 95 % intervals by a bootstrap "
             f"({REPLICATES} resamples) of "
             + ("the members, which both sweeps share (resampled together, as pairs)"
                if paired else "each sweep's members on their own") + ". Pressures in bar."
             + (" member shift p50: the median over the members of each one's own shift, "
                "with its order-statistic interval (docs/sweeps.md)." if paired else ""),
             "",
             markdown_table(shown), "", f"![distributions]({png.name})", ""]  # fmt: skip
    elasticities = _elasticities(a, b)
    if len(elasticities):
        elasticities.to_csv(out / "elasticities.csv", index=False)
        lines += ["## Elasticities side by side (medians over the members)", "",
                  markdown_table(elasticities), ""]  # fmt: skip
    path = out / "compare.md"
    path.write_text("\n".join(lines) + "\n")
    return path
