"""One member's solve: diffrax Kvaerno on the scaled vector field, status per member.

Pure JAX and free of Python control flow on values, so it can be `jit`-ed, `vmap`-ed over a
batch of `Params` and differentiated with `jax.jacfwd` (forward-mode adjoint). diffrax's own
Kvaerno solvers differentiate their implicit stages by optimistix's default implicit
adjoint (lineax's LU; diffrax has no argument for another); the fused solvers, the sweeps'
default, differentiate their unrolled chord iterations.
"""

from __future__ import annotations

from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx

from ..model import cylinder, friction
from ..model.params import Params
from .fused import FusedKvaerno3, FusedKvaerno4, FusedKvaerno5
from .linsolve import CylinderSolve, SmallInverse
from .settings import FUSED_SOLVERS, Numbers, Structure
from .status import Status

SOLVERS = {
    "FusedKvaerno3": FusedKvaerno3,
    "FusedKvaerno4": FusedKvaerno4,
    "FusedKvaerno5": FusedKvaerno5,
    "Kvaerno3": diffrax.Kvaerno3,
    "Kvaerno4": diffrax.Kvaerno4,
    "Kvaerno5": diffrax.Kvaerno5,
}
LINEAR_SOLVERS = {"cylinder": CylinderSolve, "small": SmallInverse, "lu": lx.LU}
# The end of the stroke is located by Newton on the step's interpolant to this tolerance.
EVENT_ROOT_FINDER = optx.Newton(rtol=1e-10, atol=1e-10)


class RawSolution(NamedTuple):
    """The physical trajectory (uniform samples and the solver's steps) and its outcome."""

    ts: jax.Array  # (n_save,) uniform samples for output (n_save may be 0)
    ys: tuple  # (x, v, z, p2), each (n_save,); samples after the run ended repeat y_end
    step_ts: jax.Array  # (max_steps + 1,): t = 0, then each accepted step; held after the end
    step_ys: tuple  # (x, v, z, p2) at those times
    t_end: jax.Array  # time the run ended (t1, or earlier at the end of the stroke)
    y_end: tuple  # (x, v, z, p2) scalars
    status: jax.Array  # int code, see `Status`
    num_steps: jax.Array


def _end_of_stroke(t, y, args, **kwargs):
    # Real-valued, so diffrax locates the crossing by a root find on the step's
    # interpolant instead of stopping at the end of a (possibly long) step past it.
    params, limit = args
    return y[0] * cylinder.state_scale(params)[0] - limit


def _stack_state(t, y, args):
    return jnp.stack(y)


def make_solver(structure: Structure, numbers: Numbers, *, forward: bool = False,
                in_loop: bool = False):
    """The structure's diffrax solver, its chord iteration's tolerances those of the
    step-size controller and its κ `numbers.kappa` (see `settings.DEFAULT_KAPPA`).

    `forward`: to be differentiated in forward mode outside `diffeqsolve` (which sets
    this itself): diffrax's Runge-Kutta stages then loop with `lax` rather than with
    checkpoints, which only reverse mode can go through.

    `in_loop`: for the slot loop, which rebuilds the kept Jacobians of a fused solver with
    `jacobian_reuse` itself (`fused.refresh_jacobians`)."""
    root_finder = diffrax.VeryChord(
        rtol=numbers.rtol,
        atol=numbers.atol,
        kappa=numbers.kappa,
        linear_solver=LINEAR_SOLVERS[structure.linear_solver](),
    )
    kind = {"scan_kind": "lax"} if forward and structure.solver not in FUSED_SOLVERS else {}
    if structure.jacobian_reuse:
        kind = {"jacobian_reuse": structure.jacobian_reuse, "refresh_in_step": not in_loop}
    return SOLVERS[structure.solver](root_finder=root_finder, **kind)


def make_controller(numbers: Numbers):
    """The PI step-size controller of `numbers` (traced coefficients and bounds)."""
    return diffrax.PIDController(
        rtol=numbers.rtol,
        atol=numbers.atol,
        dtmax=numbers.dt_max,
        pcoeff=numbers.pcoeff,
        icoeff=numbers.icoeff,
    )


def term(model: friction.FrictionModel) -> diffrax.ODETerm:
    """The scaled vector field of `cylinder.py` with `model`, args = the parameters."""
    return diffrax.ODETerm(lambda t, y, params: cylinder.scaled_rates(t, y, params, model))


def _hold_after(ts, ys, t_end, y_end):
    """Entries after the end of the run (+inf in diffrax) → the final time and state, so
    every downstream reduction stays finite (and differentiable)."""
    after = ~(ts <= t_end)  # also catches inf and NaN
    held_t = jnp.where(after, t_end, ts)
    held_y = tuple(jnp.where(after, e, y) for y, e in zip(ys, y_end, strict=True))
    return held_t, held_y


def solve(params: Params, structure: Structure, numbers: Numbers) -> RawSolution:
    """Integrate one member from rest; never raises on a solver failure (status instead)."""
    model = friction.get(structure.friction)
    scale = cylinder.state_scale(params)
    zero = jnp.zeros_like(jnp.asarray(params.m, dtype=float))
    limit = numbers.stop_fraction * cylinder.stroke(params)
    ts = jnp.linspace(0.0, numbers.t1, structure.n_save)
    # Metrics come from the solver's own steps (dense where the transient is fast, and
    # cheap to store: one row per step); uniform samples only when a trajectory is wanted.
    # The four states of a step are saved as one (4,) row: under `vmap` each saved leaf is
    # a scatter into its buffer per step, and 2 scatters (t, row) instead of 5 measured
    # 0.6× the cost of a step when it was chosen.
    subs = [diffrax.SubSaveAt(t1=True), diffrax.SubSaveAt(steps=True, fn=_stack_state)]
    if structure.n_save:
        subs.append(diffrax.SubSaveAt(ts=ts))
    adjoint = (
        diffrax.ForwardMode()
        if structure.adjoint == "forward"
        else diffrax.RecursiveCheckpointAdjoint()
    )
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(lambda t, y, args: cylinder.scaled_rates(t, y, args[0], model)),
        make_solver(structure, numbers),
        t0=0.0,
        t1=numbers.t1,
        dt0=None,
        y0=(zero, zero, zero, zero),
        args=(params, limit),
        saveat=diffrax.SaveAt(subs=subs),
        stepsize_controller=make_controller(numbers),
        event=diffrax.Event(_end_of_stroke, root_finder=EVENT_ROOT_FINDER),
        max_steps=structure.max_steps,
        adjoint=adjoint,
        throw=False,
    )
    unscale = lambda ys: tuple(y * s for y, s in zip(ys, scale, strict=True))  # noqa: E731
    t_end = sol.ts[0][0]
    y_end = tuple(y[0] for y in unscale(sol.ys[0]))
    # The steps, with the initial state (rest at t = 0) in front.
    step_ts = jnp.concatenate([jnp.zeros(1), sol.ts[1]])
    rows = tuple(sol.ys[1][:, i] for i in range(4))
    step_ys = tuple(jnp.concatenate([jnp.zeros(1), y]) for y in unscale(rows))
    step_ts, step_ys = _hold_after(step_ts, step_ys, t_end, y_end)
    if structure.n_save:
        _, ys = _hold_after(sol.ts[2], unscale(sol.ys[2]), t_end, y_end)
    else:
        ys = tuple(jnp.zeros(0) for _ in range(4))
    finite = jnp.all(jnp.isfinite(jnp.stack(y_end))) & jnp.all(jnp.isfinite(jnp.stack(step_ys)))
    ok = sol.result == diffrax.RESULTS.successful
    status = jnp.select(
        [
            ok & finite,
            sol.result == diffrax.RESULTS.event_occurred,
            sol.result == diffrax.RESULTS.max_steps_reached,
            ok & ~finite,
        ],
        [Status.OK, Status.END_OF_STROKE, Status.MAX_STEPS, Status.NONFINITE],
        default=Status.SOLVER_FAILED,
    )
    return RawSolution(ts, ys, step_ts, step_ys, t_end, y_end, status, sol.stats["num_steps"])
