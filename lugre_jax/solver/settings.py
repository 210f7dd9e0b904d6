"""How a member is integrated: `SolverSettings`, free of the solver's own imports.

Kept apart from `solve.py` so that code which only needs the settings (a process that
loads an exported, already traced solve: `compiled.py`) does not import diffrax.
"""

from __future__ import annotations

import equinox as eqx

from ..model import friction

SOLVER_NAMES = ("FusedKvaerno3", "Kvaerno3", "Kvaerno4", "Kvaerno5")
LINEAR_SOLVER_NAMES = ("cylinder", "small", "lu")


class SolverSettings(eqx.Module):
    """How a member is integrated; hashable, so it is a static argument of `jit`.

    - `t1`: end time [s]; `n_save`: uniform samples of the trajectory on [0, t1] for
      output (0: none, as in sweeps). Metrics are computed from the solver's own steps.
    - `rtol`, `atol`: tolerances on the scaled states (see `cylinder.state_scale`).
    - `max_steps`: a member that needs more ends with status `max_steps`; under `vmap` it
      bounds how long one stuck member holds up its batch.
    - `stop_fraction`: the run ends with status `end_of_stroke` when the piston has used
      this fraction of the available stroke V0/A2 (before the chamber volume reaches 0).
    - `dt_max`: the largest step [s]. On the plateau the solver would otherwise take
      steps of 0.3 s and more, which can carry the stage evaluations past the end of the
      stroke (V ≤ 0) before the end-of-stroke event is seen.
    - `gates`: (upper, lower) positions [m] of gate pairs; travel time between each pair.
    """

    t1: float = 2.0
    solver: str = "Kvaerno5"
    rtol: float = 1e-6
    atol: float = 1e-6
    max_steps: int = 20_000
    n_save: int = 2001
    stop_fraction: float = 0.95
    dt_max: float = 0.05
    gates: tuple[tuple[float, float], ...] = ((0.05, 0.11),)
    adjoint: str = "recursive"  # "recursive" (reverse mode) or "forward" (jax.jacfwd)
    # "cylinder" (by the Newton matrix's sparsity), "small" (unrolled 4×4 inverse) or
    # "lu" (lineax LU); see `linsolve.py`.
    linear_solver: str = "cylinder"
    friction: str = "lugre"  # a name of `friction.MODELS`
    # PI step-size control (Söderlind's 0.3/0.3, as diffrax suggests for stiff problems):
    # measured on the four-parameter sweep at rtol 1e-6 against diffrax's default I-control
    # (0/1): 1.2× the members/s and the worst plateau error 5e-6 instead of 1.4e-5.
    pcoeff: float = 0.3
    icoeff: float = 0.3

    def __check_init__(self):
        if self.solver not in SOLVER_NAMES:
            raise ValueError(
                f"solver must be one of {', '.join(SOLVER_NAMES)}, got '{self.solver}'"
            )
        if not self.t1 > 0:
            raise ValueError(f"t1 must be positive, got {self.t1}")
        if not (0 < self.rtol < 1 and 0 < self.atol < 1):
            raise ValueError(f"rtol and atol must lie in (0, 1), got {self.rtol}, {self.atol}")
        if self.max_steps < 1 or self.n_save < 0 or self.n_save == 1:
            raise ValueError("max_steps must be >= 1, and n_save 0 or >= 2")
        if not self.dt_max > 0:
            raise ValueError(f"dt_max must be positive, got {self.dt_max}")
        if not 0 < self.stop_fraction < 1:
            raise ValueError(f"stop_fraction must lie in (0, 1), got {self.stop_fraction}")
        for upper, lower in self.gates:
            if not 0 <= upper < lower:
                raise ValueError(f"gate pair ({upper}, {lower}) must satisfy 0 <= upper < lower")
        friction.get(self.friction)  # raises with the closest name for an unknown model
        if self.linear_solver not in LINEAR_SOLVER_NAMES:
            raise ValueError(
                f"linear_solver must be one of {', '.join(LINEAR_SOLVER_NAMES)}, "
                f"got '{self.linear_solver}'"
            )
        if self.adjoint not in ("recursive", "forward"):
            raise ValueError(f"adjoint must be 'recursive' or 'forward', got '{self.adjoint}'")
