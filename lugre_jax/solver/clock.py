"""diffeqsolve's book-keeping of the next step interval, for the loops of this package
that step diffrax's solvers themselves (`slot_loop.py`, `gate_loop.py`): the same step
ends as `diffeqsolve`, so the same values."""

from __future__ import annotations

import jax.numpy as jnp
from equinox import internal as eqxi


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
