"""One member, end to end: solve → metrics (+ trajectory), as a friendly Python API."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np

from ..model.params import Params
from . import metrics as metrics_mod
from .settings import SolverSettings
from .status import labels


def run_member(params: Params, settings: SolverSettings) -> dict[str, jax.Array]:
    """Metrics of one member as JAX arrays: the pure function batches `vmap` and AD use."""
    from .solve import solve  # here, not above: a loaded export needs no diffrax

    return metrics_mod.compute(solve(params, settings), params, settings)


def simulate_traced(params: Params, settings: SolverSettings):
    """(metrics, sampled trajectory) of one member, as JAX arrays."""
    from .solve import solve

    raw = solve(params, settings)
    return metrics_mod.compute(raw, params, settings), metrics_mod.trajectory(raw, params, settings)


class SimulationResult(NamedTuple):
    trajectory: dict[str, np.ndarray]  # t, x, v, a, z, p2, F, Q
    metrics: dict[str, Any]  # plain Python floats/bools/ints; status as a string


def to_python(metrics: dict[str, Any]) -> dict[str, Any]:
    """JAX scalar metrics → Python values (status code → its label)."""
    out = {}
    for key, value in metrics.items():
        value = np.asarray(value)
        if key == "status":
            out[key] = str(labels(value))
        elif value.dtype == bool:
            out[key] = bool(value)
        elif np.issubdtype(value.dtype, np.integer):
            out[key] = int(value)
        else:
            out[key] = float(value)
    return out


def simulate(params: Params | None = None, t1: float = 2.0, **settings: Any) -> SimulationResult:
    """Simulate one member from rest to `t1` [s].

    **Arguments:** `params` (default: Table 1); `t1`; any other `SolverSettings` field
    (`solver`, `rtol`, `atol`, `max_steps`, `n_save`, `gates`, ...).

    **Returns:** a `SimulationResult` with the sampled trajectory and the metrics. A solver
    failure is reported in `metrics["status"]`, never raised.
    """
    params = Params() if params is None else params
    solver_settings = SolverSettings(t1=float(t1), **settings)
    # One compiled function per settings, whatever the values (exported: `compiled.py`).
    from .compiled import member_simulator

    columns = {k: np.asarray(v, dtype=np.float64) for k, v in params.as_dict().items()}
    metric_values, traj = member_simulator(solver_settings)(columns)
    ordered = {k: metric_values[k] for k in metrics_mod.metric_names(solver_settings)}
    ordered.update(status=metric_values["status"], num_steps=metric_values["num_steps"])
    # Samples after an early end (end of stroke) only repeat the last state: drop them.
    keep = np.asarray(traj["t"]) <= float(metric_values["t_end"])
    return SimulationResult(
        trajectory={k: np.asarray(v)[keep] for k, v in traj.items()},
        metrics=to_python(ordered),
    )
