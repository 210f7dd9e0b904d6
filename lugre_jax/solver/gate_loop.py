"""Gate times of one member by a loop of its own around diffrax's step and controller: the
solve of a posterior's log-density (`studies/bayes.py`) when it observes gate times.

`solve.py` runs `diffeqsolve` and saves every step for the metrics; the slot loop keeps
every metric online for wide batches. A sampler solves a batch of a few members (its
chains) tens of thousands of times, and at that width a step costs what its kernels cost
to launch more than their arithmetic. This loop does only what gate times need: diffrax's
step (`make_solver`) and PID controller with diffeqsolve's book-keeping of the interval
(`step.py`, as the slot loop's), the bracket of each gate level's crossing (the accepted
points on both sides, as `metrics.compute` finds them among the saved steps), the status,
and it stops once the last gate is crossed. Its steps are diffeqsolve's, so its gate times
are the same (`tests/test_gate_loop.py`: equal to `member_metrics`' and so are their
derivatives), and for 2-16 members it is 1.15-1.33× as fast, values alone or with four
tangents (`benchmarks/gate_loop.py`; docs/sensitivities.md, "Bayesian calibration").

Where it differs from `member_metrics`, by design:
- it ends at the last gate, so a member that would run out of steps or fail after it
  keeps its gate times (`member_metrics` gives such a member NaN for every metric);
- the end of the stroke ends the loop at the step that passes it, with no root find on
  the interpolant: a gate level inside that last step is bracketed by the step's end, not
  by the located end of the stroke (a gate within one step of the end of the stroke only).

Derivatives: forward mode through the loop, as `sensitivity.py` through `diffeqsolve`; the
clock (step ends, error norms) carries no tangent, as diffrax stops it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import cylinder, friction
from ..model.params import Params
from . import step
from .metrics import gate_time
from .settings import Numbers, Structure
from .status import Status

PREFIXES = ("t_gate", "v_gate")


def supports(structure: Structure, columns) -> bool:
    """Whether this loop computes every one of the metrics `columns` for `structure`
    (gate times and velocities of its gates; a kept Jacobian needs the slot loop's
    refresh, so `jacobian_reuse` takes the general solve)."""
    names = {f"{prefix}{i}" for prefix in PREFIXES for i in range(structure.n_gates)}
    return structure.jacobian_reuse == 0 and bool(columns) and set(columns) <= names


def gate_metrics(params: Params, structure: Structure, numbers: Numbers) -> dict[str, jax.Array]:
    """`t_gate{i}`, `v_gate{i}` (NaN for a gate not crossed, or after a failure before the
    last gate), `status` and `num_steps` (steps attempted) of one member from rest."""
    from .solve import make_controller, make_solver, term

    model = friction.get(structure.friction)
    vector_field = term(model)
    solver, controller = make_solver(structure, numbers, forward=True), make_controller(numbers)
    t1, floor = numbers.t1, step.t1_floor(numbers.t1)
    scale = cylinder.state_scale(params)
    limit = numbers.stop_fraction * cylinder.stroke(params)
    levels = jnp.asarray(numbers.gates).reshape(-1)  # upper, lower of gate 0, then gate 1...
    t_next, state = step.start(solver, controller, vector_field, params, t1)

    def attempt(carry):
        t_prev, t_next, inv, y, state, steps, bracket, crossed, status = carry
        keep, t_prev_new, t_next_new, (inv0, inv1), y1, state1, _ = step.attempt(
            solver, controller, vector_field, t_prev, t_next, inv, y, state, params)
        t_prev_new, t_next_new = step.next_interval(keep, t_prev_new, t_next_new, t1, floor)
        t_prev_new, t_next_new, inv0, inv1 = jax.lax.stop_gradient(
            (t_prev_new, t_next_new, inv0, inv1))  # fmt: skip
        x0, v0 = y[0] * scale[0], y[1] * scale[1]
        x1, v1 = y1[0] * scale[0], y1[1] * scale[1]
        first = step.reaches_gate(keep & ~crossed, x1, levels)
        point = jnp.stack([jnp.broadcast_to(c, levels.shape) for c in (t_prev, x0, v0, t_next,
                                                                        x1, v1)])  # fmt: skip
        bracket = jnp.where(first[None], point, bracket)
        crossed = crossed | first
        steps = steps + 1
        finite = jnp.all(jnp.isfinite(jnp.stack(y1)))
        status = jnp.select(
            [keep & ~finite, keep & (x1 > limit), jnp.all(crossed) | (t_prev_new >= t1),
             steps >= structure.max_steps],
            [Status.NONFINITE, Status.END_OF_STROKE, Status.OK, Status.MAX_STEPS],
            default=-1,  # running
        )  # fmt: skip
        y = jax.tree.map(lambda a, b: jnp.where(keep, a, b), tuple(y1), y)
        state = jax.tree.map(lambda a, b: jnp.where(keep, a, b), state1, state)
        return t_prev_new, t_next_new, (inv0, inv1), y, state, steps, bracket, crossed, status

    zero, one = jnp.zeros(()), jnp.ones(())
    start = (zero, t_next, (one, one), (zero,) * 4, state, jnp.zeros((), jnp.int64),
             jnp.zeros((6, levels.shape[0])), jnp.zeros(levels.shape, bool),
             jnp.asarray(-1))  # fmt: skip
    end = jax.lax.while_loop(lambda carry: carry[-1] < 0, attempt, start)
    steps, bracket, crossed, status = end[5:]
    usable = (status == Status.OK) | (status == Status.END_OF_STROKE)
    times = gate_time(crossed & usable, bracket, levels).reshape(-1, 2)
    out = {"status": status, "num_steps": steps}
    gates = numbers.gates
    for i in range(structure.n_gates):
        travel = times[i, 1] - times[i, 0]
        out[f"t_gate{i}"] = travel
        out[f"v_gate{i}"] = (gates[i, 1] - gates[i, 0]) / travel
    return out
