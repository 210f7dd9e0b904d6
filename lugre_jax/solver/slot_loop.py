"""The slot loop, traced: `build`, the loop of a `slots.Layout` (`slot_tangents.py` adds
its forward-mode derivatives). See `slots.py` for what the loop does and for its state;
this module is imported only where the loop is traced (a worker loads the compiled loop,
`slots_compiled.solver`).

The loop is written as functions of its `Loop` (what they read of the layout): `run`
refills the slots (`load`), steps them (`step_slots`: `advance` with one member's step of
`step.py` under `vmap`, `accepted_point`, `online_metrics`, `save_grid`) and writes out
the members that ended (`finalize`).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model import cylinder, friction
from ..model.params import ALL_NAMES, Params
from ..model.stability import STABILITY_METRICS
from . import metrics as metrics_mod
from . import saveat as saveat_mod
from . import step as step_mod
from .columns import metric_names
from .saveat import SaveAt
from .settings import Numbers, Structure
from .slots import (
    ACCEPTED,
    DONE,
    IDLE,
    INV,
    NEED_HISTORY,
    NEED_TRACKS,
    PHASE,
    RUNNING,
    STEPS,
    T_NEXT,
    T_PREV,
    Finished,
    Layout,
    Queue,
    RowBlocks,
    Slots,
    empty_slots,
    flag_rows,
    track_rows,
)
from .solve import make_controller, make_solver, term
from .solver_state import SolverState
from .status import Status

_V, _P2 = 2, 4  # rows of v and p2 in a point


class Attempt(NamedTuple):
    """One attempted step of every slot (`advance`), rows × W."""

    running: jax.Array  # the slots that stepped (busy, no grid times left to save)
    keep: jax.Array  # accepted (and running)
    t_prev: jax.Array  # the step's interval
    t_next: jax.Array
    t_prev_new: jax.Array  # the next step's interval, as diffeqsolve keeps it
    t_next_new: jax.Array
    inv: tuple  # the controller's two error norms
    y1: tuple  # the scaled state at the step's end
    state: tuple  # the solver's state before the step (its Jacobian refreshed) and after
    state1: tuple
    ends: jax.Array  # (x v z p2, y0 y1 k0 k1, W): the step's interpolant, physical


def _params(matrix, delta: dict | None = None) -> Params:
    """The parameters in the rows of `matrix`, plus `delta` (name → scalar) where given."""
    delta = delta or {}
    return Params(**{name: matrix[i] + delta[name] if name in delta else matrix[i]
                     for i, name in enumerate(ALL_NAMES)})  # fmt: skip


def _interpolant(s, y0, y1, k0, k1):
    """diffrax's ThirdOrderHermitePolynomialInterpolation at s ∈ [0, 1] of the step (k: the
    derivatives times the step), in its own (Horner) form."""
    a = k0 + k1 + 2 * y0 - 2 * y1
    b = -2 * k0 - k1 - 3 * y0 + 3 * y1
    return ((a * s + b) * s + k0) * s + y0


def _interpolant_slope(s, y0, y1, k0, k1):
    a = k0 + k1 + 2 * y0 - 2 * y1
    b = -2 * k0 - k1 - 3 * y0 + 3 * y1
    return (3 * a * s + 2 * b) * s + k0


def _newton(s, x0, x1, k0, k1, limit):
    value = _interpolant(s, x0, x1, k0, k1) - limit
    slope = _interpolant_slope(s, x0, x1, k0, k1)
    return jnp.clip(s - metrics_mod.safe_div(value, slope), 0.0, 1.0)


@jax.custom_jvp
def _event_root(x0, x1, k0, k1, limit):
    """s ∈ [0, 1] where the step's interpolant of x reaches `limit`: Newton from the end
    of the step, as diffrax's event root find (8 iterations from a bracketed start)."""
    s = jnp.ones_like(x0)
    for _ in range(8):
        s = _newton(s, x0, x1, k0, k1, limit)
    return s


@_event_root.defjvp
def _event_root_jvp(primals, tangents):
    # The implicit function theorem (F(s; θ) = x(s) − limit = 0 ⇒ ds = −dF/F'), not the
    # iterations' derivatives, which would cost 8 times as much.
    s = _event_root(*primals)
    _, d_value = jax.jvp(lambda *a: _interpolant(s, *a[:4]) - a[4], primals, tangents)
    slope = _interpolant_slope(s, *primals[:4])
    return s, jnp.where((s > 0) & (s < 1), -metrics_mod.safe_div(d_value, slope), 0.0)


def _write_window(grid, start, values):
    """`grid` (rows, columns) with `values` (rows, k) written at columns start…start+k."""
    return jax.lax.dynamic_update_slice(grid, values, (jnp.zeros((), start.dtype), start))


@dataclasses.dataclass(frozen=True, eq=False)
class Loop:
    """What the functions of the loop of a `Layout` read of it, derived once (`Loop.of`):
    the friction model and vector field, the solver's state as rows, the row blocks of the
    tracks and flags, and which of them carry tangents."""

    layout: Layout
    model: friction.FrictionModel
    vector_field: object  # diffrax's ODETerm of the scaled vector field (`solve.term`)
    solver_state: SolverState
    tracks: RowBlocks
    flags: RowBlocks
    lanes: int  # slots finalized at once (at most `width`)
    track_tangents: bool  # the tracks carry tangents (peaks, gate times asked)
    history_tangents: bool  # the history carries tangents (t_settle asked)
    fresh_flags: np.ndarray  # (flags, 1): a loaded member's flags (one constant of the loop)

    @classmethod
    def of(cls, layout: Layout) -> Loop:
        structure = layout.structure
        model = friction.get(structure.friction)
        solver_state = SolverState(structure)
        assert 4 + solver_state.size == empty_slots(layout).state.shape[0]
        wanted = () if layout.sensitivity is None else layout.sensitivity[0]
        flags = flag_rows(structure.n_gates)
        fresh_flags = np.zeros((flags.size, 1))
        fresh_flags[flags["tail_max"]] = -np.inf
        fresh_flags[flags["tail_min"]] = np.inf
        return cls(
            layout, model, term(model), solver_state, track_rows(structure.n_gates), flags,
            min(layout.lanes, layout.width),
            any(m in NEED_TRACKS or m.startswith(("t_gate", "v_gate")) for m in wanted),
            any(m in NEED_HISTORY for m in wanted), fresh_flags,
        )  # fmt: skip

    @property
    def structure(self) -> Structure:
        return self.layout.structure

    @property
    def width(self) -> int:
        return self.layout.width

    @property
    def levels(self) -> int:  # gate levels: an upper and a lower one per gate
        return 2 * self.structure.n_gates

    @property
    def saveat(self) -> SaveAt | None:
        return self.layout.saveat

    @property
    def forward(self) -> bool:  # stepped with tangents (`make_solver`'s `forward`)
        return self.layout.sensitivity is not None


def build(layout: Layout):
    """The loop of `layout`: a pure function (slots, queue, numbers, drain, delta) →
    (slots, finished) (`run`). `delta` (name → scalar, for some names): added to every
    slot's parameters; zeros, the point where `with_tangents` differentiates (the
    parameters it leaves out have no tangent at all, so their derivatives are never
    computed)."""
    return functools.partial(run, Loop.of(layout))


def prepare(loop: Loop, p: Params, numbers: Numbers):
    """The first step's end and the solver's state at rest of one member (y0 = 0)."""
    solver, controller = make_solver(loop.structure, numbers), make_controller(numbers)
    t_next, state = step_mod.start(solver, controller, loop.vector_field, p, numbers.t1)
    return t_next, loop.solver_state.pack(state)


def attempt(loop: Loop, t_prev, t_next, inv, y, state, p: Params, numbers: Numbers):
    """One attempted step of one member: diffrax's step and its controller's verdict.

    Arguments and results are tuples of scalars (rows of the slots' state under
    `vmap`), not stacked vectors: batched, those would be (W, n) arrays to transpose.
    """
    solver_state = loop.solver_state
    solver = make_solver(loop.structure, numbers, forward=loop.forward, in_loop=True)
    controller = make_controller(numbers)
    keep, t_prev_new, t_next_new, (inv0, inv1), y1, state1, dense = step_mod.attempt(
        solver, controller, loop.vector_field, t_prev, t_next, inv, y,
        solver_state.unpack(state), p,
    )  # fmt: skip
    retry = solver_state.retry(solver_state.pack(state1))  # with a fresh J, same h
    if retry is not None:
        t_prev_new, t_next_new, inv0, inv1 = (jnp.where(retry, a, b) for a, b in zip(
            (t_prev, t_next, *inv), (t_prev_new, t_next_new, inv0, inv1), strict=True))
    # The physical state at both ends of the step and its derivatives times the step:
    # the cubic Hermite interpolant of diffrax's Kvaerno solvers (dense output).
    scale = cylinder.state_scale(p)
    k = dense["k"]
    ends = tuple(tuple(c * scale[i] for c in (y[i], y1[i], k[i][0], k[i][-1]))
                 for i in range(4))  # fmt: skip
    ends = jax.lax.optimization_barrier(ends)  # stacked below: computed once, not per row
    return (keep, t_prev_new, t_next_new, (inv0, inv1), tuple(y1),
            solver_state.pack(state1), ends)  # fmt: skip


def advance(loop: Loop, slots: Slots, p: Params, numbers: Numbers, t1_floor, times) -> Attempt:
    """diffrax's step and controller in every busy slot, and diffeqsolve's book-keeping
    of the next interval (never past t1; within 100 ULP of it, onto it)."""
    t1, clock = numbers.t1, slots.clock
    running = slots.counts[PHASE] == RUNNING
    if loop.saveat is not None:  # a slot whose last step has grid times left waits for them
        running = running & ~backlog(slots, times)
    t_prev, t_next = clock[T_PREV], clock[T_NEXT]
    state = loop.solver_state.refresh(tuple(slots.state[4:]), loop.vector_field, t_prev,
                                      t_next, tuple(slots.state[:4]), p, running)  # fmt: skip
    attempt_all = jax.vmap(functools.partial(attempt, loop), in_axes=(0, 0, 0, 0, 0, 0, None))
    keep, t_prev_new, t_next_new, inv, y1, state1, ends = attempt_all(
        t_prev, t_next, tuple(clock[INV]), tuple(slots.state[:4]), state, p, numbers,
    )  # fmt: skip
    keep = keep & running
    t_prev_new, t_next_new = step_mod.next_interval(keep, t_prev_new, t_next_new, t1,
                                                    t1_floor)  # fmt: skip
    ends = jnp.stack([jnp.stack(e) for e in ends])
    return Attempt(running, keep, t_prev, t_next, t_prev_new, t_next_new, inv, y1, state,
                   state1, ends)  # fmt: skip


def accepted_point(a: Attempt, p: Params, numbers: Numbers):
    """(crossed, t_event, point): where the step ends the stroke (the root of
    x(t) − limit on the interpolant) and the accepted point (t, x, v, z, p2) as one
    (5, W) array: the event's, or the step's end."""
    limit = numbers.stop_fraction * cylinder.stroke(p)
    x0, x1 = a.ends[0, 0], a.ends[0, 1]
    crossed = a.keep & (x0 - limit <= 0) & (x1 - limit > 0)
    # The root find only in iterations where some slot's stroke ends (a conditional on
    # the whole batch, so XLA skips it; its operands are a few rows, not the buffers).
    s = jax.lax.cond(jnp.any(crossed), lambda e, lim: _event_root(*e, lim),
                     lambda e, lim: jnp.ones_like(lim), a.ends[0], limit)  # fmt: skip
    t_event = a.t_prev + s * (a.t_next - a.t_prev)
    y_point = jnp.where(crossed, _interpolant(s, *(a.ends[:, j] for j in range(4))),
                        a.ends[:, 1])  # fmt: skip
    t_point = jnp.where(crossed, t_event, a.t_next)
    # Materialized once: XLA would otherwise fuse the root find into each consumer
    # below and repeat it for every element of theirs (measured: 2× a step's cost).
    point = jax.lax.optimization_barrier(jnp.concatenate([t_point[None], y_point]))
    return crossed, t_event, point


def online_metrics(loop: Loop, slots: Slots, keep, point, t_point, y_point, numbers: Numbers):
    """The tracks and flags (by row block name) updated on the accepted point (`point`,
    and its t and (x, v, z, p2)): the running maxima of v and p2 with their neighbours,
    the gate brackets, the tail's extremes, non-finite values; and the point's v. The
    status is `step`'s."""
    last, tr, fl = slots.last, slots.tracks, slots.flags
    tracks, flags, width = loop.tracks, loop.flags, loop.width
    new_tracks, new_flags = {}, {}
    for tag, c in (("v", _V), ("p", _P2)):
        top, after, wait = tr[tracks[tag + "_top"]], tr[tracks[tag + "_after"]], fl[
            flags[tag + "_wait"]][0]
        higher = keep & (point[c] > top[c])
        first_after = keep & ~higher & (wait > 0)
        new_tracks[tag + "_top"] = jnp.where(higher, point, top)
        new_tracks[tag + "_before"] = jnp.where(higher, last, tr[tracks[tag + "_before"]])
        new_tracks[tag + "_after"] = jnp.where(higher | first_after, point, after)
        new_flags[tag + "_wait"] = jnp.where(higher, 1.0, jnp.where(first_after, 0.0, wait))
    level = numbers.gates.reshape(-1, 1)
    crossed_gate = fl[flags["crossed"]]
    first = step_mod.reaches_gate(keep & (crossed_gate == 0), y_point[0], level)
    bracket = jnp.stack([last[0], last[1], last[2], t_point, y_point[0], y_point[1]])
    gates = tr[tracks["gates"]].reshape(loop.levels, 6, width)
    new_tracks["gates"] = jnp.where(first[:, None], bracket, gates).reshape(-1, width)
    new_flags["crossed"] = jnp.where(first, 1.0, crossed_gate)
    v_point = y_point[1]
    tail = keep & (t_point >= metrics_mod.SETTLED_TAIL * numbers.t1)
    tail_max, tail_min = fl[flags["tail_max"]][0], fl[flags["tail_min"]][0]
    new_flags["tail_max"] = jnp.where(tail, jnp.maximum(tail_max, v_point), tail_max)
    new_flags["tail_min"] = jnp.where(tail, jnp.minimum(tail_min, v_point), tail_min)
    finite = jnp.all(jnp.isfinite(point), axis=0)
    new_flags["nonfinite"] = jnp.where(keep & ~finite, 1.0, fl[flags["nonfinite"]][0])
    return new_tracks, new_flags, v_point


def step_slots(loop: Loop, slots: Slots, p: Params, numbers: Numbers, t1_floor, times) -> Slots:
    """One attempted step in every busy slot (`advance`), its accepted point
    (`accepted_point`), the online update of its metrics (`online_metrics`), how the
    member ends, and the history and saved grid.

    Written for all slots at once (arrays of shape (W,) and (rows, W)): only diffrax's
    step and controller are `vmap`-ed, so XLA sees plain elementwise code here.
    """
    t1, clock, counts = numbers.t1, slots.clock, slots.counts
    flags, max_steps, width = loop.flags, loop.structure.max_steps, loop.width
    a = advance(loop, slots, p, numbers, t1_floor, times)
    running, keep, t_prev, t_next = a.running, a.keep, a.t_prev, a.t_next
    crossed, t_event, point = accepted_point(a, p, numbers)
    t_point, y_point = point[0], point[1:]
    new_tracks, new_flags, v_point = online_metrics(loop, slots, keep, point, t_point,
                                                    y_point, numbers)  # fmt: skip

    steps = counts[STEPS] + running
    accepted = counts[ACCEPTED] + keep
    t_prev_new = jnp.where(crossed, t_event, a.t_prev_new)
    done_ok = running & (t_prev_new >= t1)
    done_budget = running & ~done_ok & ~crossed & (steps >= max_steps)
    status = jnp.select(
        [crossed, done_budget, new_flags["nonfinite"] > 0],
        [Status.END_OF_STROKE, Status.MAX_STEPS, Status.NONFINITE],
        default=Status.OK,
    )
    ending = crossed | done_ok | done_budget
    new_flags["status"] = jnp.where(ending, status.astype(jnp.float64),
                                    slots.flags[flags["status"]][0])  # fmt: skip
    if not loop.track_tangents:
        new_tracks = jax.lax.stop_gradient(new_tracks)
    # The point's column in the history (max_steps: none, dropped by the scatter).
    column = jnp.where(keep, accepted - 1, max_steps)
    recorded = jnp.stack([t_point, v_point])
    if not loop.history_tangents:
        recorded = jax.lax.stop_gradient(recorded)
    # The clock and the flags carry no tangents: the step times are not differentiated
    # (a member's time of the end of its stroke is, through `last`), and the flags
    # (the tail's extremes for `settled`, the status) have no derivatives. Otherwise
    # the event time's tangent would flow into every later step size of the slot.
    new_clock = jnp.concatenate([jnp.stack([jnp.where(running, t_prev_new, t_prev),
                                            jnp.where(running, a.t_next_new, t_next)]),
                                 jnp.where(running, jnp.stack(a.inv), clock[INV])])  # fmt: skip
    new_flags = jnp.concatenate([jnp.atleast_2d(new_flags[name]) for name in flags.rows])
    phase = jnp.where(ending, DONE, counts[PHASE])
    saved = {}
    if loop.saveat is not None:
        bounds = jax.lax.stop_gradient(jnp.stack([t_prev, t_next, t_point]))
        step_rows = jnp.concatenate([bounds, a.ends.reshape(-1, width)])
        pending = jnp.where(keep, step_rows, slots.pending)
        saved = save_grid(loop, pending, slots.cursor, slots.grid, phase != IDLE, times)
    y1, state, state1, solver_state = a.y1, a.state, a.state1, loop.solver_state
    return Slots(
        params=slots.params,
        clock=jax.lax.stop_gradient(new_clock),
        state=jnp.where(keep, jnp.stack(y1 + state1), slots.state) if not solver_state.reuse
        else jnp.concatenate([jnp.where(keep, jnp.stack(y1), slots.state[:4]),
                              solver_state.merge(keep, running, jnp.stack(state1),
                                                 jnp.stack(state))]),  # fmt: skip
        last=jnp.where(keep, point, slots.last),
        tracks=jnp.concatenate([new_tracks[name] for name in loop.tracks.rows]),
        flags=jax.lax.stop_gradient(new_flags),
        counts=jnp.stack([phase, steps, accepted]).astype(jnp.int32),
        member=slots.member,
        history=slots.history.at[:, jnp.arange(width), column].set(recorded, mode="drop"),
        **saved,
    )  # fmt: skip


def backlog(slots: Slots, times):
    """The slots whose last accepted step still covers grid times not evaluated."""
    n = times.shape[0]
    cursor = slots.cursor
    return (cursor < n) & (times[jnp.clip(cursor, 0, n - 1)] <= slots.pending[saveat_mod.BOUND])


def save_grid(loop: Loop, pending, cursor, grid, active, times):
    """The states at the next `per_iteration` grid times of each active slot that its
    pending step covers, on the step's interpolant; the cursor moved past them."""
    n, k, width = times.shape[0], loop.saveat.per_iteration, loop.width
    index = cursor[None] + jnp.arange(k)[:, None]  # (k, W)
    t_grid = times[jnp.clip(index, 0, n - 1)]
    ok = active & (index < n) & (t_grid <= pending[saveat_mod.BOUND])
    t0, t_end = pending[saveat_mod.T0], pending[saveat_mod.T1]
    s = (t_grid - t0) / (t_end - t0)
    coefficients = pending[saveat_mod.PENDING - 4 * len(saveat_mod.STATES):]
    coefficients = coefficients.reshape(len(saveat_mod.STATES), 4, 1, width)
    values = _interpolant(s, *(coefficients[:, j] for j in range(4)))  # (4, k, W)
    # Each slot writes a window of k grid times at its cursor (the grid has k spare
    # columns, so a window never needs clamping): one scatter index per slot. Its
    # columns past the times reached (not `ok`) are past the new cursor: read by no one.
    grid = jax.vmap(_write_window)(grid, cursor, jnp.moveaxis(values, -1, 0))
    cursor = (cursor + jnp.sum(ok, axis=0)).astype(jnp.int32)
    return {"pending": pending, "cursor": cursor, "grid": grid}


def finalize_lanes(loop: Loop, slots: Slots, index, delta, numbers: Numbers):
    """The metrics of the ended members in the slots `index` (lanes: the last axis):
    rows in the order of `output_columns`, without the derivatives."""
    tracks, flags, model = loop.tracks, loop.flags, loop.model
    take = lambda m: m[:, index]  # noqa: E731
    p = _params(take(slots.params), delta)
    # The finished values all carry tangents: without `delta`, the stability's root find
    # and roots get none where their derivatives are not asked (docs/performance.md).
    wanted = () if loop.layout.sensitivity is None else loop.layout.sensitivity[0]
    asked = any(m in STABILITY_METRICS for m in wanted)
    stability_params = p if asked else _params(take(slots.params))
    last, tr, fl, counts = (take(m) for m in (slots.last, slots.tracks, slots.flags,
                                               slots.counts))  # fmt: skip
    status = fl[flags["status"]][0].astype(jnp.int32)
    t_end, y_end = last[0], tuple(last[1:])
    v_end = y_end[1]
    history_t, history_v = slots.history[0, index], slots.history[1, index]

    def peak(tag, c):
        top, before, after = (tr[tracks[tag + part]] for part in ("_top", "_before", "_after"))
        rate = lambda q: cylinder.rates(tuple(q[1:]), p, model, q[0])[c - 1]  # noqa: E731
        use_after = metrics_mod.peak_interval(rate(top), top[0] > 0)
        lo = jnp.where(use_after, top, before)
        hi = jnp.where(use_after, after, top)
        return metrics_mod.refined_peak(lo[0], lo[c], rate(lo), hi[0], hi[c], rate(hi),
                                        top[c])  # fmt: skip

    v_peak, t_peak = peak("v", _V)
    p2_peak, _ = peak("p", _P2)
    bracket = jnp.moveaxis(tr[tracks["gates"]].reshape(loop.levels, 6, loop.lanes), 1, 0)
    level = numbers.gates.reshape(-1, 1)
    crossings = metrics_mod.gate_time(fl[flags["crossed"]] > 0, bracket, level)
    out = metrics_mod.outputs(
        status, t_end, y_end, p, model,
        is_settled=metrics_mod.settled(fl[flags["tail_max"]][0], fl[flags["tail_min"]][0],
                                       v_end),
        v_peak=v_peak, t_peak=t_peak, p2_peak=p2_peak,
        t_settle=jax.vmap(metrics_mod.settle_time_of_history)(
            history_t, history_v, counts[ACCEPTED], t_end, v_end),
        gate_times=[(crossings[2 * i], crossings[2 * i + 1])
                    for i in range(loop.structure.n_gates)],
        gates=numbers.gates, stability_params=stability_params,
    )  # fmt: skip
    out["status"] = status
    out["num_steps"] = counts[STEPS]
    return jnp.stack([jnp.asarray(out[name], dtype=jnp.float64) for name in out])


def trajectory_lanes(loop: Loop, slots: Slots, index, delta, times):
    """The saved variables on the grid of the members in the slots `index`: the grid's
    times at or before 0 at rest, those the member reached as evaluated, the others NaN
    (its run ended first). A slot's grid is not cleared when a member is loaded: the
    columns at and past its cursor are whatever an earlier member left there."""
    saveat = loop.saveat
    p = _params(slots.params[:, index], delta)
    columns = jnp.arange(saveat.n_times)
    reached = columns[None, :] < slots.cursor[index, None]  # (lanes, G)
    at_rest = (times <= 0.0)[None, :]
    grid = slots.grid[index, :, : saveat.n_times]  # (lanes, 4, G)
    grid = jnp.where(at_rest[:, None], 0.0, jnp.where(reached[:, None], grid, jnp.nan))
    ys = tuple(jnp.moveaxis(grid, 0, -1))  # each (G, lanes)
    lane_p = jax.tree.map(lambda a: a[None], p)  # broadcast along the grid
    signals = metrics_mod.signals(ys, lane_p, loop.model, times[:, None])
    return jnp.stack([signals[name] for name in saveat.variables])


def finalize(loop: Loop, slots: Slots, finished: Finished, delta, numbers: Numbers, times):
    """Write up to `lanes` ended members to `finished`; their slots become idle."""
    done = slots.counts[PHASE] == DONE
    if loop.saveat is not None:
        done = done & ~backlog(slots, times)
    (index,) = jnp.nonzero(done, size=loop.lanes, fill_value=0)
    valid = jnp.arange(loop.lanes) < jnp.sum(done)
    values = finalize_lanes(loop, slots, index, delta, numbers)
    position = jnp.where(valid, finished.count + jnp.cumsum(valid) - 1,
                         finished.member.shape[0])  # fmt: skip
    freed = jnp.zeros(loop.width, bool).at[index].max(valid)
    if loop.saveat is not None:
        finished = finished._replace(trajectories=finished.trajectories.at[
            :, :, position].set(trajectory_lanes(loop, slots, index, delta, times),
                                mode="drop"))  # fmt: skip
    finished = finished._replace(
        values=finished.values.at[:, position].set(values, mode="drop"),
        member=finished.member.at[position].set(slots.member[index], mode="drop"),
        count=finished.count + jnp.sum(valid),
    )
    counts = slots.counts.at[PHASE].set(jnp.where(freed, IDLE, slots.counts[PHASE]))
    return slots._replace(counts=counts), finished


def load(loop: Loop, slots: Slots, queue: Queue, prepared, loaded, times):
    """Fill the idle slots with the next members of the queue."""
    width = loop.width
    idle = slots.counts[PHASE] == IDLE
    index = loaded + jnp.cumsum(idle) - 1
    take = idle & (index < queue.length)
    index = jnp.clip(index, 0, queue.member.shape[0] - 1)
    t_next, state = prepared
    zeros = lambda rows: jnp.zeros((rows, width))  # noqa: E731
    clock = jnp.concatenate([zeros(1), t_next[None, index], jnp.ones((2, width))])
    start = jnp.concatenate([zeros(4), state[:, index]])
    counts = jnp.zeros((3, width), jnp.int32).at[PHASE].set(RUNNING)
    slots = Slots(
        params=jnp.where(take, queue.params[:, index], slots.params),
        clock=jnp.where(take, clock, slots.clock),
        state=jnp.where(take, start, slots.state),
        last=jnp.where(take, 0.0, slots.last),
        tracks=jnp.where(take, 0.0, slots.tracks),
        flags=jnp.where(take, loop.fresh_flags, slots.flags),
        counts=jnp.where(take, counts, slots.counts),
        member=jnp.where(take, queue.member[index], slots.member),
        history=slots.history,
        **(fresh_saved(slots, take, times) if loop.saveat is not None else {}),
    )
    return slots, loaded + jnp.sum(take)


_FRESH_PENDING = np.zeros((saveat_mod.PENDING, 1))
_FRESH_PENDING[saveat_mod.T1] = 1.0  # a pending step [0, 1] ending at 0: rest, y0 = 0


def fresh_saved(slots: Slots, take, times):
    """The trajectory fields of newly loaded slots: a pending step at rest, the cursor
    past the grid's times at or before 0. The grid itself is left as it is (rewriting a
    slot's whole grid at every load was a large part of saving's cost):
    `trajectory_lanes` reads only the columns before the cursor."""
    at_rest = jnp.sum(times <= 0.0).astype(jnp.int32)
    return {"pending": jnp.where(take, _FRESH_PENDING, slots.pending),
            "cursor": jnp.where(take, at_rest, slots.cursor).astype(jnp.int32),
            "grid": slots.grid}


def run(loop: Loop, slots: Slots, queue: Queue, numbers: Numbers, drain, times=None,
        delta=None, values=None, trajectories=None):  # fmt: skip
    """The loop of `build`: the queue's members run in the slots (see the module docstring)."""
    layout = loop.layout
    delta = {} if delta is None else delta
    queue_p = _params(queue.params, delta)
    prepare_all = jax.vmap(functools.partial(prepare, loop), in_axes=(0, None), out_axes=(0, 0))
    t_next, state = prepare_all(queue_p, numbers)
    prepared = (t_next, jnp.stack(state))
    t1_floor = step_mod.t1_floor(numbers.t1)
    size = queue.member.shape[0] + loop.width
    if values is None:
        values = blank_values(layout)
    if loop.saveat is not None and trajectories is None:
        trajectories = blank_trajectories(layout)
    finished = Finished(
        values=values, member=jnp.full(size, -1, jnp.int64),
        count=jnp.zeros((), jnp.int64), iterations=jnp.zeros((), jnp.int64),
        member_steps=jnp.zeros((), jnp.int64), trajectories=trajectories,
    )  # fmt: skip

    def body(carry):
        slots, finished, loaded = carry

        def inner(_, carry):
            slots, busy = carry
            busy = busy + jnp.sum(slots.counts[PHASE] == RUNNING)
            p = _params(slots.params, delta)
            return step_slots(loop, slots, p, numbers, t1_floor, times), busy

        slots, busy = jax.lax.fori_loop(0, layout.inner, inner,
                                        (slots, jnp.zeros((), jnp.int64)))  # fmt: skip
        slots, finished = finalize(loop, slots, finished, delta, numbers, times)
        slots, loaded = load(loop, slots, queue, prepared, loaded, times)
        finished = finished._replace(iterations=finished.iterations + layout.inner,
                                     member_steps=finished.member_steps + busy)  # fmt: skip
        return slots, finished, loaded

    def more(carry):
        slots, _, loaded = carry
        return (loaded < queue.length) | (drain & jnp.any(slots.counts[PHASE] != IDLE))

    slots, loaded = load(loop, slots, queue, prepared, jnp.zeros((), jnp.int64), times)
    slots, finished, _ = jax.lax.while_loop(more, body, (slots, finished, loaded))
    return slots, finished


def blank_values(layout: Layout) -> jax.Array:
    """`Finished.values` before any member has finished: NaN."""
    rows = len(metric_names(layout.structure)) + 2
    return jnp.full((rows, layout.queue + layout.width), jnp.nan)


def blank_trajectories(layout: Layout) -> jax.Array:
    """`Finished.trajectories` before any member has finished: NaN."""
    saveat = layout.saveat
    return jnp.full((len(saveat.variables), saveat.n_times, layout.queue + layout.width),
                    jnp.nan)  # fmt: skip
