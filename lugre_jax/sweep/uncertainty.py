"""A finished sweep's table → what run.json says of its outputs: statistics of every
metric and derivative with intervals, the probability of each `[spec]`, which input's
spread matters, and the estimates' convergence with the number of members (`uq/`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..model.names import unit
from ..solver.columns import DERIVED_METRICS, NOT_DIFFERENTIABLE, derivative_name, metric_names
from ..uq import summary as uq_summary
from . import sampling
from .config import SweepConfig


def summarized_columns(config: SweepConfig) -> list[str]:
    """The metrics (but the `settled` flag) and the derivative columns asked for."""
    columns = [m for m in metric_names(config.simulation) if m != "settled"]
    columns += list(DERIVED_METRICS)
    sens = config.sensitivity
    if sens is not None:
        columns += [derivative_name(m, p) for m in sens.metrics for p in sens.wrt]
    return columns


def tracked_metrics(config: SweepConfig) -> list[str]:
    """The metrics whose importance and convergence are reported: those with a spec, else
    those with sensitivities, else the plateau velocity."""
    if config.spec:
        return list(dict.fromkeys(limit.metric for limit in config.spec))
    if config.sensitivity is not None:
        return list(config.sensitivity.metrics)
    return ["v_plateau"]


def summarize(table, config: SweepConfig, stages: tuple[int, ...] = ()) -> dict[str, Any]:
    """{"summary", "spec", "importance", "convergence"} of run.json (NaN as null)."""
    status = table["status"].to_numpy()
    columns = {c: table[c].to_numpy(dtype=float) for c in summarized_columns(config)
               if c in table}  # fmt: skip
    described = uq_summary.describe(columns, status, seed=config.seed)
    # Each entry names its unit (SI, as the table's column: Pa for pressures).
    out: dict[str, Any] = {"summary": {c: {"unit": unit(c), **entry}
                                       for c, entry in described.items()}}  # fmt: skip
    out["spec"] = {limit.metric: uq_summary.probability(columns[limit.metric], limit.low,
                                                        limit.high, status)
                   for limit in config.spec}  # fmt: skip
    varied = sampling.varied_names(config)
    wrt = set(config.sensitivity.wrt) if config.sensitivity is not None else set()
    out["importance"] = {
        metric: uq_summary.importance(
            table, metric, varied,
            {p: derivative_name(metric, p) for p in varied
             if p in wrt and metric not in NOT_DIFFERENTIABLE})
        for metric in tracked_metrics(config)
    }  # fmt: skip
    sizes = uq_summary.stage_sizes(len(table), stages)
    specs = {limit.metric: (limit.low, limit.high) for limit in config.spec}
    out["convergence"] = uq_summary.convergence(table, tracked_metrics(config), specs, sizes,
                                                seed=config.seed)  # fmt: skip
    # The member counts before each --extend: the report's convergence figure marks them.
    out["convergence"]["grown_from"] = [int(k) for k in stages]
    return json_safe(out)


def json_safe(value):
    """NaN and ±inf as null, numpy scalars as Python numbers: strict JSON."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
