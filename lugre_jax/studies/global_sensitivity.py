"""Global sensitivity of sweep outputs: Sobol indices (SALib) and DGSM bounds (autodiff).

The inputs are the varied parameters mapped to the unit cube (log-scaled ones uniform in
log), as sampled by `sweep.sampling.saltelli_unit_samples`.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..solver.columns import derivative_name

MIN_BLOCKS = 16  # Saltelli blocks below which no index is given: its interval is too wide


def sobol_indices(table: pd.DataFrame, config, metric: str) -> dict:
    """First-order and total Sobol indices with 95 % confidence intervals, per parameter.

    Saltelli's design is N blocks of D + 2 members (SALib: A, AB_1 … AB_D, B); a member
    without a value (a failed solve, the end of the stroke) spoils its block's estimate,
    so those blocks are dropped and the indices are computed from the others, with the
    count stated. They are then the indices over the region of inputs where members
    finish; with fewer than `MIN_BLOCKS` complete blocks none is given.
    """
    from SALib.analyze import sobol as salib_sobol

    from ..sweep.sampling import salib_problem

    y = table.sort_values("member")[metric].to_numpy(dtype=float)
    blocks = y.reshape(config.n, len(config.params) + 2)
    complete = np.isfinite(blocks).all(axis=1)
    entry = {"metric": metric, "blocks": int(config.n), "dropped_blocks": int((~complete).sum()),
             "failed_members": int((~np.isfinite(y)).sum())}  # fmt: skip
    if complete.sum() < MIN_BLOCKS:
        return {**entry, "computed": False,
                "reason": f"{int(complete.sum())} of {config.n} Saltelli blocks have every "
                          f"member's {metric} (at least {MIN_BLOCKS} are needed)"}  # fmt: skip
    result = salib_sobol.analyze(salib_problem(config), blocks[complete].ravel(),
                                 calc_second_order=False, seed=config.seed)  # fmt: skip
    return {
        **entry,
        "computed": True,
        "params": list(config.varied),
        **{key: [float(v) for v in result[key]] for key in ("S1", "S1_conf", "ST", "ST_conf")},
    }


def dgsm_bounds(table: pd.DataFrame, config, metric: str) -> dict:
    """Derivative-based global sensitivity: ν_i = E[(∂y/∂u_i)²] and the bound on ST_i.

    For an input uniform on [0, 1] (u_i), ST_i ≤ ν_i / (π²·Var(y)) (Sobol' & Kucherenko
    2009). ∂y/∂u_i comes from the autodiff derivative columns through the inverse CDF of
    the parameter's distribution.
    """
    ok = table[np.isfinite(table[metric])]
    variance = float(np.var(ok[metric].to_numpy()))
    out = {"metric": metric, "params": [], "nu": [], "ST_upper_bound": []}
    for spec in config.params:
        column = derivative_name(metric, spec.name)
        if column not in ok:
            continue
        # ∂y/∂u = ∂y/∂θ·dθ/du, θ = F⁻¹(u): (high − low) for a uniform parameter,
        # θ·log(high/low) for a log-uniform one, 1/pdf(θ) for any distribution.
        du = spec.marginal().dppf(ok[spec.name].to_numpy()) * ok[column].to_numpy()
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
