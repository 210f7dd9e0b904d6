"""Every default of the package, in one table: what a setting is when it is not given.

Two kinds of entry point integrate members, and their defaults differ where their work does:

- `API`: `SolverSettings()`, `simulate` and `lugre-jax simulate`, one member at a time,
  looked at as a trajectory: uniform samples of it (`n_save`), the fifth-order method, and a
  step budget large enough that a slow member finishes (there is no second pass).
- `CONFIG`: a TOML file's `[simulation]`: sweeps and the design studies (calibrate, target,
  robust, bayes), which solve many members, or one many times: the cheapest variant that
  meets the accuracy (`benchmarks/engine_variants.py`), no samples (metrics
  come from the solver's own steps), and a first-pass budget that bounds a stuck member's
  cost, the few that need more being retried with `EXECUTION["retry_max_steps"]`.

Everything else is the same for both. docs/sweeps.md states these values
(`tests/test_defaults.py` checks that it does). Plain data, imports nothing: every layer
reads it, the CLI's parser included.
"""

from __future__ import annotations

from typing import Any

# `SolverSettings`' fields (docs in `solver/settings.py`), as the Python API fills them.
API: dict[str, Any] = {
    "t1": 2.0,
    "solver": "Kvaerno5",
    "rtol": 1e-6,
    "atol": 1e-6,
    "max_steps": 20_000,
    "n_save": 2001,
    "stop_fraction": 0.95,
    "dt_max": 0.05,
    "gates": ((0.05, 0.11),),
    "adjoint": "recursive",
    "linear_solver": "cylinder",
    "friction": "lugre",
    # Söderlind's PI control for stiff problems, as diffrax suggests: more members/s and
    # a smaller worst plateau error than I-control (`benchmarks/engine_variants.py`).
    "pcoeff": 0.3,
    "icoeff": 0.3,
    "kappa": None,  # the solver's own (`solver/settings.py`)
    # A new Jacobian every step: reuse is slower on these members (docs/performance.md,
    # "The Newton iteration"; `benchmarks/jacobian_reuse.py`).
    "jacobian_reuse": 0,
}

# A config file's `[simulation]`: `API` but for the sweep's measured choices.
CONFIG: dict[str, Any] = {
    **API,
    # The cheapest method whose worst v(t1) error on the four-parameter ranges stays
    # below 1e-5 (`benchmarks/engine_variants.py`), as one fused step: the same method,
    # compiled faster (`benchmarks/fused_vs_diffrax.py`).
    "solver": "FusedKvaerno4",
    # Above the ~1500 steps a four-parameter member needs at t1 = 2 s; every metric
    # reduces over the max_steps + 1 saved steps, so a larger budget costs members/s
    # (`benchmarks/engine_variants.py`).
    "max_steps": 2048,
    "n_save": 0,
}

# `[execution]` (`sweep/config.Execution`; the sizes are measured in docs/performance.md).
EXECUTION: dict[str, Any] = {
    "batching": "slots",
    "width": 256,
    "segment": 2048,
    "chunk_size": 256,
    "workers": 2,
    "order": "cost",
    "retry_max_steps": 50_000,
}

# `[sweep]` and `[sensitivity]`.
SWEEP: dict[str, Any] = {"method": "sobol", "seed": 0}
SENSITIVITY: dict[str, Any] = {"metrics": ("v_plateau",)}

# `[output]` (`sweep/trajectories.py`): which members' trajectories are saved when the table
# does not say (at most this many: a smaller sweep saves every member), and of what.
OUTPUT: dict[str, Any] = {"trajectories": 100, "variables": ("x", "v", "p2", "F")}
