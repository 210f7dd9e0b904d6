"""The columns of a run's results: the metrics, status, step count and derivatives.

Plain names (no JAX), shared by the solvers, the sweep's table and config checks.
"""

from __future__ import annotations

FLOAT_METRICS = (
    "v_plateau", "settled", "v_peak", "t_peak", "p2_peak", "p2_plateau",
    "F_plateau", "x_end", "t_end", "t_settle",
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
