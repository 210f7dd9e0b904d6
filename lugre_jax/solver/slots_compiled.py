"""The compiled slot loop of a `slots.Layout`: loaded from disk where it was compiled
before (`compiled.py`), else traced (`slot_loop.py`, `slot_tangents.py`), exported and
compiled once."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .settings import SolverSettings
from .slots import N_PARAMS, Finished, Layout, Queue, Slots, empty_slots, zero_tangents

_solvers: dict = {}


def solver(layout: Layout):
    """The compiled loop of `layout`, once per process (and exported for the next one):
    `fn(slots, queue, numbers, drain)` → (slots, finished), or, with `layout.sensitivity`,
    `fn(slots, tangents, queue, numbers, drain)` → (slots, tangents, finished); with
    `layout.saveat`, the grid's times come last. The numbers (t1, tolerances, gate
    positions...) and the times are inputs: one compile serves every value."""
    if layout not in _solvers:
        from ..compiled import exported, register_namedtuples

        register_namedtuples(Slots, Queue, Finished)
        _solvers[layout] = exported("slots", lambda: traced(layout), signature(layout), layout)
    return _solvers[layout]


def signature(layout: Layout) -> tuple:
    """The loop's call signature (`jax.ShapeDtypeStruct` leaves), as `solver` describes it."""
    empty = empty_slots(layout)
    slots = jax.tree.map(_spec, empty)
    queue = Queue(jax.ShapeDtypeStruct((N_PARAMS, layout.queue), jnp.float64),
                  jax.ShapeDtypeStruct((layout.queue,), jnp.int64),
                  jax.ShapeDtypeStruct((), jnp.int64))  # fmt: skip
    numbers = SolverSettings(gates=((0.5, 1.0),) * layout.structure.n_gates).numbers()
    drain = jax.ShapeDtypeStruct((), jnp.bool_)
    if layout.sensitivity is None:
        example = (slots, queue, numbers.example(), drain)
    else:
        tangents = jax.tree.map(_spec, zero_tangents(empty, layout))
        example = (slots, tangents, queue, numbers.example(), drain)
    if layout.saveat is not None:  # the grid's times, an input as the numbers are
        example += (jax.ShapeDtypeStruct((layout.saveat.n_times,), jnp.float64),)
    return example


def traced(layout: Layout):
    """The loop's function to trace (only where the loop is not exported already)."""
    from .slot_loop import build
    from .slot_tangents import with_tangents

    run = build(layout)
    if layout.sensitivity is None:
        return run
    return with_tangents(run, layout)


def _spec(x) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(x.shape, x.dtype)
