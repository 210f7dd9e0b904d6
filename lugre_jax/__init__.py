"""lugre_jax: batch simulation of a hydraulic cylinder with LuGre friction (JAX + diffrax).

float64 is not switched on here: entry points (CLI, tests, benchmarks) call
`lugre_jax.runtime.configure()`, or set `jax.config.update("jax_enable_x64", True)`; the
notebook's functions (`run_sweep`, `design`) call it themselves where it was not.

The public names below are imported on first use (PEP 562), so `import lugre_jax` and the
CLI's start-up import neither JAX nor diffrax until they are needed; this lets the CLI set
`EQX_ON_ERROR` before equinox is imported (see `compiled.py`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import lazy_getattr

__version__ = "0.1.0"

_PUBLIC = {
    "PARAM_NAMES": "model.params",
    "ParameterError": "model.params",
    "Params": "model.params",
    "SimulationResult": "solver.member",
    "run_member": "solver.member",
    "simulate": "solver.member",
    "SolverSettings": "solver.settings",
    "Status": "solver.status",
    "SteadyState": "model.steady",
    "steady_state": "model.steady",
    "load": "sweep.results",
    "open_trajectories": "sweep.results",
    "run_sweep": "api.sweeps",
    "Sweep": "api.sweeps",
    "design": "api.designs",
    "Design": "api.designs",
    "close": "execution.warm",
}

__all__ = [  # noqa: RUF022 - grouped as in _PUBLIC
    "PARAM_NAMES", "ParameterError", "Params", "SimulationResult", "run_member", "simulate",
    "SolverSettings", "Status", "SteadyState", "steady_state", "load", "open_trajectories",
    "run_sweep", "Sweep", "design", "Design", "close",
]  # fmt: skip
assert sorted(__all__) == sorted(_PUBLIC)


__getattr__ = lazy_getattr(__name__, _PUBLIC)


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))


if TYPE_CHECKING:
    from .api.designs import Design, design
    from .api.sweeps import Sweep, run_sweep
    from .execution.warm import close
    from .model.params import PARAM_NAMES, ParameterError, Params
    from .model.steady import SteadyState, steady_state
    from .solver.member import SimulationResult, run_member, simulate
    from .solver.settings import SolverSettings
    from .solver.status import Status
    from .sweep.results import load, open_trajectories
