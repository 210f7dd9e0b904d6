"""One member, end to end: solve → metrics (+ trajectory), as a friendly Python API."""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import numpy as np

from ..compiled import exported
from ..defaults import API
from ..model.params import Params, columns_example
from . import metrics as metrics_mod
from .columns import metric_names
from .settings import Numbers, SolverSettings, Structure
from .status import labels


def member_metrics(params: Params, structure: Structure, numbers: Numbers) -> dict[str, jax.Array]:
    """Metrics of one member as JAX arrays: the pure function batches, AD and exports use."""
    from .solve import solve  # here, not above: a loaded export needs no diffrax

    return metrics_mod.compute(solve(params, structure, numbers), params, structure, numbers)


def run_member(params: Params, settings: SolverSettings) -> dict[str, jax.Array]:
    """Metrics of one member (JAX arrays); `jit`, `vmap` and differentiate it freely."""
    return member_metrics(params, settings.structure(), settings.numbers())


def simulate_traced(params: Params, structure: Structure, numbers: Numbers):
    """(metrics, sampled trajectory) of one member, as JAX arrays."""
    from .solve import solve

    raw = solve(params, structure, numbers)
    return (metrics_mod.compute(raw, params, structure, numbers),
            metrics_mod.trajectory(raw, params, structure))  # fmt: skip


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


_simulators: dict = {}


def member_simulator(structure: Structure, numbers: Numbers):
    """(columns, numbers) → (metrics, trajectory) for one member, compiled once per
    structure (whatever the numbers) and exported for the next process."""
    if structure not in _simulators:

        def fn(columns: dict, numbers: Numbers):
            return simulate_traced(Params(**columns), structure, numbers)

        example = (columns_example(()), numbers.example())
        _simulators[structure] = exported("member", lambda: fn, example, structure)
    return _simulators[structure]


def simulate(params: Params | None = None, t1: float = API["t1"],
             **settings: Any) -> SimulationResult:  # fmt: skip
    """Simulate one member from rest to `t1` [s].

    **Arguments:** `params` (default: Table 1); `t1`; any other `SolverSettings` field
    (`solver`, `rtol`, `atol`, `max_steps`, `n_save`, `gates`, ...).

    **Returns:** a `SimulationResult` with the sampled trajectory and the metrics. A solver
    failure is reported in `metrics["status"]`, never raised.
    """
    params = Params() if params is None else params
    solver_settings = SolverSettings(t1=float(t1), **settings)
    structure, numbers = solver_settings.structure(), solver_settings.numbers()
    columns = {k: np.asarray(v, dtype=np.float64) for k, v in params.as_dict().items()}
    metric_values, traj = member_simulator(structure, numbers)(columns, numbers)
    ordered = {k: metric_values[k] for k in metric_names(structure)}
    ordered.update(status=metric_values["status"], num_steps=metric_values["num_steps"])
    # Samples after an early end (end of stroke) only repeat the last state: drop them.
    keep = np.asarray(traj["t"]) <= float(metric_values["t_end"])
    return SimulationResult(
        trajectory={k: np.asarray(v)[keep] for k, v in traj.items()},
        metrics=to_python(ordered),
    )
