"""One member's step, for the loops of this package that step diffrax's solvers themselves
(`slot_loop.py`, `gate_loop.py`): its start from rest, one attempted step with the PID
controller's verdict, diffeqsolve's book-keeping of the next interval, and the first
accepted point at or past a gate level. The same start, steps and step ends as
`diffeqsolve`, so the same values.

`start` and `attempt` are one member's (the slot loop `vmap`s them over its slots); the
others are elementwise, for one member or a batch's rows alike. The caller makes the
solver and the controller (`solve.make_solver`, `make_controller`), so that this module
imports no diffrax.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from equinox import internal as eqxi

# The first step attempted, as diffeqsolve attempts it with dt0=None: diffrax selects an
# initial step for a bare ODETerm only, and diffeqsolve passes its term wrapped (for the
# direction of time), so it starts from 0.01 s (then dt_max clips it and rejections shrink
# it). The same start keeps the loops' steps diffeqsolve's.
FIRST_STEP = 0.01


def start(solver, controller, vector_field, p, t1):
    """(t_next, the solver's state) of a member at rest (t = 0, y0 = 0): the end of its
    first step, never past t1, and the state its first step starts from."""
    zero = jnp.zeros(())
    y0 = (zero,) * 4
    t_next, _ = controller.init(vector_field, zero, t1, y0, FIRST_STEP, p, solver.func,
                                solver.error_order(vector_field))  # fmt: skip
    t_next = jnp.minimum(t_next, t1)
    return t_next, solver.init(vector_field, zero, t_next, y0, p)


def attempt(solver, controller, vector_field, t_prev, t_next, inv, y, state, p):
    """One attempted step from t_prev to t_next of the scaled state `y` (a tuple) and the
    solver's `state`, and the controller's verdict on it, with `inv` its two error norms
    of the last steps.

    **Returns:** (keep, t_prev_new, t_next_new, inv_new, y1, state1, dense): whether the
    step is accepted, the next interval as the controller proposes it (`next_interval`
    bounds it), its error norms, the state at the step's end and diffrax's dense output.
    A NaN error is an infinite one: the step is rejected, as diffeqsolve rejects it.
    """
    y1, y_error, dense, state1, _ = solver.step(vector_field, t_prev, t_next, y, p, state,
                                                False)  # fmt: skip
    y_error = jax.tree.map(lambda e: jnp.where(jnp.isnan(e), jnp.inf, e), y_error)
    keep, t_prev_new, t_next_new, _, (inv0, inv1, _), _ = controller.adapt_step_size(
        t_prev, t_next, y, y1, p, y_error, solver.error_order(vector_field), (*inv, False)
    )
    return keep, t_prev_new, t_next_new, (inv0, inv1), y1, state1, dense


def t1_floor(t1):
    """The time from which a step end is rounded onto t1: diffeqsolve rounds an end within
    100 ULP of t1 onto it."""
    floor = t1
    for _ in range(100):
        floor = eqxi.prevbefore(floor)
    return floor


def next_interval(keep, t_prev_new, t_next_new, t1, floor):
    """The controller's next (t_prev, t_next), never past t1: an end beyond `floor` becomes
    t1 after an accepted step, and halfway to t1 after a rejected one, as diffeqsolve does."""
    t_prev_new = jnp.minimum(t_prev_new, t1)
    clipped = jnp.where(keep, t1, t_prev_new + 0.5 * (t1 - t_prev_new))
    return t_prev_new, jnp.where(t_next_new > floor, clipped, t_next_new)


def reaches_gate(unreached, x, level):
    """Whether an accepted point at travel `x` is the first at or past the gate `level`
    (`unreached`: the point is accepted and the level was not reached before). A level at
    0 is where every run starts: never reached. The crossing lies between this point and
    the last one (`metrics.gate_time` of the two)."""
    return unreached & (x >= level) & (level > 0)
