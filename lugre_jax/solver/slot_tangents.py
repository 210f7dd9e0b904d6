"""The slot loop's forward-mode derivatives (`with_tangents`): the loop of `slot_loop.build`
pushed through `jax.jvp` once per parameter, its tangents part of the state between calls."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .columns import metric_names
from .settings import Numbers
from .slot_loop import blank_trajectories, blank_values
from .slots import Layout, Queue, Slots, differentiable_fields


def with_tangents(run, layout: Layout):
    """`run` with forward-mode derivatives of the requested metrics with respect to each
    member's own `wrt` parameters, pushed through the same loop (`jax.jvp`, batched over
    the parameters). Members do not interact (a slot's arithmetic is its own), so one
    tangent direction per parameter, the same for every slot, serves every member at once;
    it enters as the tangent of `delta`, so no slot carries the parameters' tangents.

    The slots' tangents (`zero_tangents` to start) are part of the state between calls.
    Call it as `fn(slots, tangents, queue, numbers, drain[, times])` → (slots, tangents,
    finished), the derivative rows appended to `finished.values` (see `output_columns`);
    with saved trajectory sensitivities, `finished.trajectories` gets the derivatives of
    the saved variables appended along its first axis, (1 + wrt) × variables rows
    (`slots.trajectory_rows`).
    """
    metrics, wrt = layout.sensitivity
    names = metric_names(layout.structure) + ("status", "num_steps")
    rows = np.asarray([names.index(m) for m in metrics])
    # One direction per parameter of `wrt`, over those parameters only: the others get
    # no tangent (not a zero one), so no derivative with respect to them is computed.
    basis = {name: np.eye(len(wrt))[j] for j, name in enumerate(wrt)}
    origin = {name: np.zeros(()) for name in wrt}
    fields = differentiable_fields(layout)
    saved_tangents = layout.saveat is not None and layout.saveat.sensitivities

    def fn(slots: Slots, tangents, queue: Queue, numbers: Numbers, drain, times=None):
        # The finished members' outputs enter with a tangent already (zero, one per
        # direction) rather than gaining one in the loop: JAX's fixed points over which
        # carries have tangents, and which are batched, then take one trace of the loop
        # body each instead of two (the trace of the four-parameter loop: 3.1 → 2.6-2.8 s).
        outputs = {"values": blank_values(layout)}
        if saved_tangents:
            outputs["trajectories"] = blank_trajectories(layout)

        def primal(floats, blank, delta):
            state, finished = run(slots._replace(**floats), queue, numbers, drain, times,
                                  delta, blank["values"], blank.get("trajectories"))  # fmt: skip
            out = {name: getattr(state, name) for name in fields}
            differentiated = {"values": finished.values[rows]}
            if saved_tangents:
                differentiated["trajectories"] = finished.trajectories
            return (out, differentiated), (state, finished)

        def one_direction(state_tangent, outputs_tangent, direction):
            floats = {name: getattr(slots, name) for name in fields}
            _, (state_out, outputs_out), aux = jax.jvp(
                primal, (floats, outputs, origin), (state_tangent, outputs_tangent, direction),
                has_aux=True,
            )  # fmt: skip
            return aux, state_out, outputs_out

        zero = jax.tree.map(lambda a: jnp.zeros((len(wrt), *a.shape)), outputs)
        one_each = jax.vmap(one_direction, out_axes=(None, 0, 0))
        aux, tangents, derivatives = one_each(tangents, zero, basis)
        state, finished = aux
        # (wrt, metrics, size) → rows in the order (metric, parameter) of `output_columns`.
        values = jnp.swapaxes(derivatives["values"], 0, 1).reshape(len(rows) * len(wrt), -1)
        finished = finished._replace(values=jnp.concatenate([finished.values, values]))
        if saved_tangents:
            # (wrt, variables, G, size) → rows in the order (variable, parameter).
            d = jnp.swapaxes(derivatives["trajectories"], 0, 1)
            d = d.reshape(-1, *d.shape[2:])
            finished = finished._replace(
                trajectories=jnp.concatenate([finished.trajectories, d]))
        return state, tangents, finished

    return fn
