"""The columns of a run's results: the metrics, status, step count and derivatives.

Plain names (no JAX), shared by the solvers, the sweep's table and config checks.
"""

from __future__ import annotations

FLOAT_METRICS = (
    "v_plateau", "settled", "v_peak", "t_peak", "p2_peak", "p2_plateau",
    "F_plateau", "x_end", "t_end", "t_settle", "stability_margin", "judder_frequency",
)  # fmt: skip
# Metrics that have no derivative: a flag, and the end time (t1 or the end of the stroke).
NOT_DIFFERENTIABLE = ("settled", "t_end")


def gate_names(n_gates: int) -> tuple[str, ...]:
    return tuple(name for i in range(n_gates) for name in (f"t_gate{i}", f"v_gate{i}"))


def metric_names(settings) -> tuple[str, ...]:
    """Names of the float/bool metrics, in table order (gates last).

    `settings`: a `SolverSettings` or its `Structure`.
    """
    n_gates = getattr(settings, "n_gates", None)
    if n_gates is None:
        n_gates = len(settings.gates)
    return FLOAT_METRICS + gate_names(n_gates)


def derivative_name(metric: str, param: str) -> str:
    return f"d_{metric}_d_{param}"


def elasticity_name(metric: str, param: str) -> str:
    return f"e_{metric}_{param}"


# Metrics the results table derives from the solver's own (no solve computes them):
# overshoot = v_peak / v_plateau - 1, the peak's excess over the plateau.
DERIVED_METRICS = ("overshoot",)


def derived_derivatives(metrics, wrt) -> list[str]:
    """The derivative columns of the derived metrics, where their inputs' are asked for."""
    if {"v_peak", "v_plateau"} <= set(metrics):
        return [derivative_name("overshoot", p) for p in wrt]
    return []


def add_derived(columns: dict, wrt=()) -> dict:
    """`columns` with `overshoot` and, where v_peak's and v_plateau's derivatives to a
    parameter are there, overshoot's (the quotient rule)."""
    import numpy as np

    out = dict(columns)
    if "v_peak" not in out or "v_plateau" not in out:
        return out
    peak, plateau = (np.asarray(out[k], dtype=float) for k in ("v_peak", "v_plateau"))
    with np.errstate(divide="ignore", invalid="ignore"):
        out["overshoot"] = peak / plateau - 1
        for p in wrt:
            dpeak, dplateau = derivative_name("v_peak", p), derivative_name("v_plateau", p)
            if dpeak in out and dplateau in out:
                out[derivative_name("overshoot", p)] = (
                    out[dpeak] * plateau - peak * out[dplateau]) / plateau**2
    return out
