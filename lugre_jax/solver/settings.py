"""How a member is integrated: `SolverSettings`, split into structure and numbers.

A compiled solve depends on the *structure* of the settings (which solver, friction model,
linear solver, buffer sizes, how many gates): these are static, part of every cache key.
The *numbers* (end time, tolerances, step bounds, controller coefficients, gate positions)
are traced inputs, so one compile serves every value: a what-if study that changes t1 or
rtol reuses the compiled solve.

Plain data, free of JAX: a sweep's coordinator reads and checks settings without
importing it, and a process that only loads an exported solve (`compiled.py`) does not
import diffrax.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

if TYPE_CHECKING:
    import numpy as np

from ..defaults import API
from ..errors import InputError
from ..model.names import FRICTION_MODELS, check_choice

FUSED_SOLVERS = ("FusedKvaerno3", "FusedKvaerno4", "FusedKvaerno5")  # `fused.py`
SOLVER_NAMES = (*FUSED_SOLVERS, "Kvaerno3", "Kvaerno4", "Kvaerno5")
LINEAR_SOLVER_NAMES = ("cylinder", "small", "lu")
# The chord iteration's κ: the fused solvers reject a step whose two iterations have not
# converged (see `fused.py`), so they use the loose end of Hairer & Wanner's 0.01-0.1;
# diffrax's solvers iterate on, and keep their own default.
DEFAULT_KAPPA = dict.fromkeys(FUSED_SOLVERS, 0.1)
DIFFRAX_KAPPA = 0.01


@dataclasses.dataclass(frozen=True)
class SolverSettings:
    """How a member is integrated (hashable: a static argument of a compiled solve).

    The defaults are the Python API's (`defaults.API`); a config file's `[simulation]`
    starts from `defaults.CONFIG`.

    - `t1`: end time [s]; `n_save`: uniform samples of the trajectory on [0, t1] for
      output (0: none, as in sweeps). Metrics are computed from the solver's own steps.
    - `rtol`, `atol`: tolerances on the scaled states (see `cylinder.state_scale`).
    - `max_steps`: a member that needs more ends with status `max_steps`; it also sizes
      the per-member buffer of steps that `t_settle` is computed from.
    - `stop_fraction`: the run ends with status `end_of_stroke` when the piston has used
      this fraction of the available stroke V0/A2 (before the chamber volume reaches 0).
    - `dt_max`: the largest step [s]. On the plateau the solver would otherwise take
      steps of 0.3 s and more, which can carry the stage evaluations past the end of the
      stroke (V ≤ 0) before the end-of-stroke event is seen.
    - `gates`: (upper, lower) positions [m] of gate pairs; travel time between each pair.
    - `pcoeff`, `icoeff`: PI step-size control (Söderlind's 0.3/0.3, as diffrax suggests
      for stiff problems), faster and more accurate here than diffrax's default I-control
      (0/1): `benchmarks/engine_variants.py`.
    - `kappa`: the chord iteration's convergence constant (None: the solver's default).
    - `jacobian_reuse`: a fused solver keeps each member's Jacobian for up to this many
      steps (0: a new one every step; `fused.ReuseState`, docs/performance.md).
    """

    t1: float = API["t1"]
    solver: str = API["solver"]
    rtol: float = API["rtol"]
    atol: float = API["atol"]
    max_steps: int = API["max_steps"]
    n_save: int = API["n_save"]
    stop_fraction: float = API["stop_fraction"]
    dt_max: float = API["dt_max"]
    gates: tuple[tuple[float, float], ...] = API["gates"]
    adjoint: str = API["adjoint"]  # "recursive" (reverse mode) or "forward" (jax.jacfwd)
    # "cylinder" (by the Newton matrix's sparsity), "small" (unrolled 4×4 inverse) or
    # "lu" (lineax LU); see `linsolve.py`.
    linear_solver: str = API["linear_solver"]
    friction: str = API["friction"]  # a name of `friction.MODELS`
    pcoeff: float = API["pcoeff"]
    icoeff: float = API["icoeff"]
    kappa: float | None = API["kappa"]
    jacobian_reuse: int = API["jacobian_reuse"]

    def __post_init__(self):
        if self.solver not in SOLVER_NAMES:
            raise InputError(
                f"solver must be one of {', '.join(SOLVER_NAMES)}, got '{self.solver}'"
            )
        if not self.t1 > 0:
            raise InputError(f"t1 must be positive, got {self.t1}")
        if not (0 < self.rtol < 1 and 0 < self.atol < 1):
            raise InputError(f"rtol and atol must lie in (0, 1), got {self.rtol}, {self.atol}")
        if self.max_steps < 1 or self.n_save < 0 or self.n_save == 1:
            raise InputError("max_steps must be >= 1, and n_save 0 or >= 2")
        if not self.dt_max > 0:
            raise InputError(f"dt_max must be positive, got {self.dt_max}")
        if not 0 < self.stop_fraction < 1:
            raise InputError(f"stop_fraction must lie in (0, 1), got {self.stop_fraction}")
        for upper, lower in self.gates:
            # A gate at 0 is where every run starts: it is never crossed.
            if not 0 < upper < lower:
                raise InputError(f"gate pair ({upper}, {lower}) must satisfy 0 < upper < lower")
        check_choice(self.friction, FRICTION_MODELS, "friction model")
        # Gates as tuples of floats, however given (lists from a config, numpy values).
        object.__setattr__(self, "gates", tuple((float(a), float(b)) for a, b in self.gates))
        if self.linear_solver not in LINEAR_SOLVER_NAMES:
            raise InputError(
                f"linear_solver must be one of {', '.join(LINEAR_SOLVER_NAMES)}, "
                f"got '{self.linear_solver}'"
            )
        if self.adjoint not in ("recursive", "forward"):
            raise InputError(f"adjoint must be 'recursive' or 'forward', got '{self.adjoint}'")
        if self.kappa is not None and not 0 < self.kappa < 1:
            raise InputError(f"kappa must lie in (0, 1), got {self.kappa}")
        if self.jacobian_reuse < 0 or (self.jacobian_reuse and self.solver not in FUSED_SOLVERS):
            raise InputError(f"jacobian_reuse must be >= 0, and 0 for {self.solver}, got "
                             f"{self.jacobian_reuse}")

    def structure(self) -> Structure:
        """What a compiled solve depends on: part of every cache key."""
        return Structure(
            solver=self.solver,
            friction=self.friction,
            linear_solver=self.linear_solver,
            adjoint=self.adjoint,
            n_save=self.n_save,
            max_steps=self.max_steps,
            n_gates=len(self.gates),
            jacobian_reuse=self.jacobian_reuse,
        )

    def numbers(self) -> Numbers:
        """The values a compiled solve takes as traced inputs."""
        import numpy as np  # here: the CLI's parser reads this module's names

        kappa = self.kappa if self.kappa is not None else DEFAULT_KAPPA.get(
            self.solver, DIFFRAX_KAPPA
        )
        scalar = lambda x: np.asarray(x, dtype=np.float64)  # noqa: E731
        return Numbers(
            t1=scalar(self.t1),
            rtol=scalar(self.rtol),
            atol=scalar(self.atol),
            dt_max=scalar(self.dt_max),
            stop_fraction=scalar(self.stop_fraction),
            pcoeff=scalar(self.pcoeff),
            icoeff=scalar(self.icoeff),
            kappa=scalar(kappa),
            gates=np.asarray(self.gates, dtype=np.float64).reshape(len(self.gates), 2),
        )


@dataclasses.dataclass(frozen=True)
class Structure:
    """The static part of `SolverSettings` (hashable; a compiled solve is built per value)."""

    solver: str
    friction: str
    linear_solver: str
    adjoint: str
    n_save: int
    max_steps: int
    n_gates: int
    jacobian_reuse: int = 0


class Numbers(NamedTuple):
    """The numeric part of `SolverSettings`, as float64 arrays (traced inputs; a pytree).

    `gates` has shape (n_gates, 2); everything else is a scalar.
    """

    t1: np.ndarray
    rtol: np.ndarray
    atol: np.ndarray
    dt_max: np.ndarray
    stop_fraction: np.ndarray
    pcoeff: np.ndarray
    icoeff: np.ndarray
    kappa: np.ndarray
    gates: np.ndarray

    def example(self) -> Numbers:
        """The call signature (`jax.ShapeDtypeStruct` leaves), for `jax.export`."""
        import jax
        import numpy as np

        return Numbers(*(jax.ShapeDtypeStruct(np.shape(x), np.float64) for x in self))
