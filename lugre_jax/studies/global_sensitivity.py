"""Global sensitivity of sweep outputs: Sobol indices (SALib) and DGSM bounds (autodiff).

The inputs are the varied parameters mapped to the unit cube (log-scaled ones uniform in
log), as sampled by `sweep.sampling.saltelli_unit_samples`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..solver.columns import derivative_name


def sobol_indices(table: pd.DataFrame, config, metric: str) -> dict:
    """First-order and total Sobol indices with 95 % confidence intervals, per parameter.

    Needs every member: a failed member (NaN) would bias the estimators, so the indices
    are reported as not computed, with the count of failed members.
    """
    from SALib.analyze import sobol as salib_sobol

    from ..sweep.sampling import salib_problem

    y = table.sort_values("member")[metric].to_numpy(dtype=float)
    failed = int(np.isnan(y).sum())
    if failed:
        return {"metric": metric, "computed": False, "failed_members": failed}
    result = salib_sobol.analyze(salib_problem(config), y, calc_second_order=False,
                                 seed=config.seed)  # fmt: skip
    return {
        "metric": metric,
        "computed": True,
        "params": list(config.varied),
        **{key: [float(v) for v in result[key]] for key in ("S1", "S1_conf", "ST", "ST_conf")},
    }


def dgsm_bounds(table: pd.DataFrame, config, metric: str) -> dict:
    """Derivative-based global sensitivity: ν_i = E[(∂y/∂u_i)²] and the bound on ST_i.

    For an input uniform on [0, 1] (u_i), ST_i ≤ ν_i / (π²·Var(y)) (Sobol' & Kucherenko
    2009). ∂y/∂u_i comes from the autodiff derivative columns: (high − low)·∂y/∂θ for a
    linear parameter, θ·log(high/low)·∂y/∂θ for a log-scaled one.
    """
    ok = table[np.isfinite(table[metric])]
    variance = float(np.var(ok[metric].to_numpy()))
    out = {"metric": metric, "params": [], "nu": [], "ST_upper_bound": []}
    for spec in config.params:
        column = derivative_name(metric, spec.name)
        if column not in ok:
            continue
        d = ok[column].to_numpy()
        if spec.scale == "log":
            du = ok[spec.name].to_numpy() * np.log(spec.high / spec.low) * d
        else:
            du = (spec.high - spec.low) * d
        nu = float(np.mean(du**2))
        out["params"].append(spec.name)
        out["nu"].append(nu)
        out["ST_upper_bound"].append(nu / (np.pi**2 * variance) if variance > 0 else float("nan"))
    return out


def analyse(table: pd.DataFrame, config) -> dict:
    """Sobol indices and DGSM bounds for every sensitivity metric of a global sweep."""
    sens = config.sensitivity
    return {
        "method": sens.global_method,
        "base_samples": config.n,
        "members": len(table),
        "sobol": [sobol_indices(table, config, m) for m in sens.metrics],
        "dgsm": [dgsm_bounds(table, config, m) for m in sens.metrics],
    }
