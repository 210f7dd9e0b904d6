"""Continuous batching: W slots step the members of a queue, and a slot whose member ends
takes the next one, inside one compiled loop.

`vmap` over a chunk of members (the chunked path, `batch.py`) runs every member until the
slowest of the chunk ends. Here each of W slots holds one member. Every iteration of the
loop attempts one step of diffrax's solver (`FusedKvaerno3.step`, or any Kvaerno's) in
every busy slot, adapts its step size with diffrax's `PIDController` as `diffeqsolve`
does, and updates the member's metrics online. A member ends at t1, at the end of the
stroke (located on the step's interpolant, as diffrax's event root find does), or at its
step budget; its slot is then finalized (metrics written out with the member's id) and
refilled from the queue. A call stops once the queue is loaded, so the slots carry their
members over to the next call; `drain=True` runs them to their ends. On the same members
the metrics equal `diffeqsolve`'s bit for bit where XLA vectorizes both alike (tested).

The state of a slot (`Slots`), rows × W:
- `params` (16), `clock` (t_prev, t_next and the controller's two error norms: no
  derivatives, as diffrax stops them), `state` (the scaled y and the solver's own state);
- what the metrics need, updated on each accepted point: `last` (the point (t, x, v, z,
  p2)), `tracks` (the running maxima of v and p2 with the points around them, for their
  Hermite refinement; for each gate level the points on both sides of its crossing) and
  `flags` (v's extremes over the last 10 % of the run, the status, ...);
- `history` (2, W, max_steps): t and v of every accepted point. `t_settle`, the last time
  v leaves a band around the final value (known only at the end), is the one metric that
  needs the whole history: 16 bytes per step and slot (8.4 MB for 256 slots of 2048
  steps), written once per step and read only for the slots being finalized.

XLA's CPU backend runs every kernel of the loop body for all W slots, so work done rarely
is batched: ended slots are finalized `lanes` at a time (their state gathered into a
narrow batch), once every `inner` steps; the queue's members are prepared (first step,
f at rest) for a whole call before the loop.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from equinox import internal as eqxi

from ..model import cylinder, friction
from ..model.params import ALL_NAMES, Params
from . import metrics as metrics_mod
from .columns import derivative_name, metric_names
from .settings import Numbers, SolverSettings, Structure
from .status import Status

IDLE, RUNNING, DONE = 0, 1, 2
N_PARAMS = len(ALL_NAMES)
# The first step attempted, as diffeqsolve attempts it with dt0=None: diffrax selects an
# initial step for a bare ODETerm only, and diffeqsolve passes its term wrapped (for the
# direction of time), so it starts from 0.01 s (then dt_max clips it and rejections shrink
# it). The same start keeps the two loops' steps the same.
FIRST_STEP = 0.01
_PHASE, _STEPS, _ACCEPTED = 0, 1, 2  # rows of `Slots.counts`
_T_PREV, _T_NEXT, _INV = 0, 1, slice(2, 4)  # rows of `Slots.clock`
POINT = 5  # a point: t, x, v, z, p2
_V, _P2 = 2, 4  # rows of v and p2 in a point
# Metrics by the part of the state their derivatives need.
_NEED_TRACKS = ("v_peak", "t_peak", "p2_peak")
_NEED_HISTORY = ("t_settle",)


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static shape of a slot loop: a key of its compiled function.

    - `structure`: the solver settings' structure (`max_steps` sizes the history);
    - `width`: slots; `queue`: members per call; `lanes`: slots finalized at once;
    - `inner`: steps between two rounds of finalizing and refilling;
    - `sensitivity`: None, or (metrics, wrt) for derivative columns (forward mode).
    """

    structure: Structure
    width: int = 256
    queue: int = 4096
    lanes: int = 16
    inner: int = 16
    sensitivity: tuple[tuple[str, ...], tuple[str, ...]] | None = None


class _Rows:
    """Named row blocks of a state matrix."""

    def __init__(self, *blocks: tuple[str, int]):
        self.rows, offset = {}, 0
        for name, size in blocks:
            self.rows[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def __getitem__(self, name: str) -> slice:
        return self.rows[name]


def _tracks(n_gates: int) -> _Rows:
    return _Rows(("v_top", POINT), ("v_before", POINT), ("v_after", POINT),
                 ("p_top", POINT), ("p_before", POINT), ("p_after", POINT),
                 ("gates", 6 * 2 * n_gates))  # fmt: skip


def _flags(n_gates: int) -> _Rows:
    return _Rows(("v_wait", 1), ("p_wait", 1), ("tail_max", 1), ("tail_min", 1),
                 ("nonfinite", 1), ("status", 1), ("crossed", 2 * n_gates))  # fmt: skip


class Slots(NamedTuple):
    """The loop state (see the module docstring); the last axis (W) is the slots'."""

    params: jax.Array  # (16, W) float64, in the order of `ALL_NAMES`
    clock: jax.Array  # (4, W) float64
    state: jax.Array  # (4 + S, W) float64
    last: jax.Array  # (5, W) float64
    tracks: jax.Array  # (30 + 12 G, W) float64
    flags: jax.Array  # (6 + 2 G, W) float64
    counts: jax.Array  # (3, W) int32: phase, steps, accepted steps
    member: jax.Array  # (W,) int64: the member's id (-1: none)
    history: jax.Array  # (2, W, max_steps) float64: t and v of each accepted point


class Queue(NamedTuple):
    """Members waiting for a slot: their parameters and ids (a fixed-size segment)."""

    params: jax.Array  # (16, Q) float64
    member: jax.Array  # (Q,) int64
    length: jax.Array  # () int64: how many of the Q are real


class Finished(NamedTuple):
    """The members that ended during a call, in the order they ended."""

    values: jax.Array  # (len(output_columns), Q + W) float64; the first `count` are real
    member: jax.Array  # (Q + W,) int64
    count: jax.Array  # () int64
    iterations: jax.Array  # () int64: loop iterations (each a step of every slot)
    member_steps: jax.Array  # () int64: steps attempted by busy slots


def output_columns(layout: Layout) -> tuple[str, ...]:
    """The rows of `Finished.values`: the metrics, status, num_steps, then derivatives."""
    names = metric_names(layout.structure) + ("status", "num_steps")
    if layout.sensitivity is not None:
        metrics, wrt = layout.sensitivity
        names += tuple(derivative_name(m, p) for m in metrics for p in wrt)
    return names


class _SolverState:
    """The solver's state (a pytree, e.g. FSAL's f) as rows of float64, and back."""

    def __init__(self, structure: Structure):
        from .solve import make_solver, term

        numbers = SolverSettings().numbers()
        solver, vector_field = make_solver(structure, numbers), term(friction.get("lugre"))
        zero = jnp.zeros(())
        shapes = jax.eval_shape(
            lambda p: solver.init(vector_field, zero, zero + 1e-3, (zero,) * 4, p), Params()
        )
        leaves, self.tree = jax.tree.flatten(shapes)
        self.dtypes = [leaf.dtype for leaf in leaves]
        self.size = len(leaves)

    def pack(self, state) -> tuple:
        return tuple(jnp.asarray(leaf, jnp.float64) for leaf in jax.tree.leaves(state))

    def unpack(self, rows):
        leaves = [jnp.asarray(rows[i]).astype(dtype) for i, dtype in enumerate(self.dtypes)]
        return jax.tree.unflatten(self.tree, leaves)


def _state_size(structure: Structure) -> int:
    """Leaves of the solver's state: FusedKvaerno3 keeps f at the start of the step (one per
    state); others are asked (which imports diffrax)."""
    return 4 if structure.solver == "FusedKvaerno3" else _SolverState(structure).size


def empty_slots(layout: Layout) -> Slots:
    """Every slot idle (the parameters are Table 1's, so idle lanes compute finite values).

    NumPy arrays: made eagerly with `jnp`, each would be a small XLA computation that a
    fresh worker compiles or fetches from the cache before its first call."""
    w, structure = layout.width, layout.structure
    table1 = np.asarray([float(v) for v in Params().as_dict().values()])
    clock = np.zeros((4, w))
    clock[_T_NEXT] = 1e-6
    clock[_INV] = 1.0
    zeros = lambda rows: np.zeros((rows, w))  # noqa: E731
    return Slots(
        params=np.repeat(table1[:, None], w, axis=1),
        clock=clock,
        state=zeros(4 + _state_size(structure)),
        last=zeros(POINT),
        tracks=zeros(_tracks(structure.n_gates).size),
        flags=zeros(_flags(structure.n_gates).size),
        counts=np.zeros((3, w), np.int32),
        member=np.full(w, -1, np.int64),
        history=np.zeros((2, w, structure.max_steps)),
    )


def make_queue(columns: dict[str, np.ndarray], member: np.ndarray, layout: Layout) -> Queue:
    """A segment of the queue: `columns` (every name of `ALL_NAMES`, equal lengths ≤ Q)
    padded to Q with copies of the last member (valid parameters, never loaded)."""
    n, q = len(member), layout.queue
    if not 0 <= n <= q:
        raise ValueError(f"a queue segment holds at most {q} members, got {n}")
    params = np.tile(np.asarray([float(v) for v in Params().as_dict().values()])[:, None],
                     (1, q))  # fmt: skip
    for i, name in enumerate(ALL_NAMES):
        if n:
            values = np.asarray(columns[name], dtype=np.float64)
            params[i, :n] = values
            params[i, n:] = values[-1]
    ids = np.full(q, -1, np.int64)
    ids[:n] = member
    return Queue(params, ids, np.asarray(n, np.int64))


def _params(matrix) -> Params:
    return Params(**{name: matrix[i] for i, name in enumerate(ALL_NAMES)})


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


def build(layout: Layout):
    """The loop of `layout`: a pure function (slots, queue, numbers, drain, delta) →
    (slots, finished). `delta` (16,): added to every slot's parameters; zeros, except as
    the point where `with_tangents` differentiates."""
    from .solve import make_controller, make_solver, term

    structure = layout.structure
    model = friction.get(structure.friction)
    vector_field = term(model)
    solver_state = _SolverState(structure)
    assert 4 + solver_state.size == empty_slots(layout).state.shape[0]
    tracks, flags = _tracks(structure.n_gates), _flags(structure.n_gates)
    levels = 2 * structure.n_gates
    width, lanes, max_steps = layout.width, layout.lanes, structure.max_steps
    wanted = () if layout.sensitivity is None else layout.sensitivity[0]
    forward = layout.sensitivity is not None
    track_tangents = any(m in _NEED_TRACKS or m.startswith(("t_gate", "v_gate")) for m in wanted)
    history_tangents = any(m in _NEED_HISTORY for m in wanted)

    def prepare(p: Params, numbers: Numbers):
        """The first step's end and the solver's state at rest of one member (y0 = 0)."""
        solver, controller = make_solver(structure, numbers), make_controller(numbers)
        zero = jnp.zeros(())
        y0 = (zero,) * 4
        t_next, _ = controller.init(vector_field, zero, numbers.t1, y0, FIRST_STEP, p,
                                    solver.func, solver.error_order(vector_field))  # fmt: skip
        t_next = jnp.minimum(t_next, numbers.t1)
        return t_next, solver_state.pack(solver.init(vector_field, zero, t_next, y0, p))

    def attempt(t_prev, t_next, inv, y, state, p: Params, numbers: Numbers):
        """One attempted step of one member: diffrax's step and its controller's verdict.

        Arguments and results are tuples of scalars (rows of the slots' state under
        `vmap`), not stacked vectors: batched, those would be (W, n) arrays to transpose.
        """
        solver = make_solver(structure, numbers, forward=forward)
        controller = make_controller(numbers)
        y1, y_error, dense, state1, _ = solver.step(vector_field, t_prev, t_next, y, p,
                                                    solver_state.unpack(state), False)  # fmt: skip
        y_error = jax.tree.map(lambda e: jnp.where(jnp.isnan(e), jnp.inf, e), y_error)
        keep, t_prev_new, t_next_new, _, (inv0, inv1, _), _ = controller.adapt_step_size(
            t_prev, t_next, y, y1, p, y_error, solver.error_order(vector_field), (*inv, False)
        )
        # The physical state at both ends of the step and its derivatives times the step:
        # the cubic Hermite interpolant of diffrax's Kvaerno solvers (dense output).
        scale = cylinder.state_scale(p)
        k = dense["k"]
        ends = tuple(tuple(c * scale[i] for c in (y[i], y1[i], k[i][0], k[i][-1]))
                     for i in range(4))  # fmt: skip
        ends = jax.lax.optimization_barrier(ends)  # stacked below: computed once, not per row
        return (keep, t_prev_new, t_next_new, (inv0, inv1), tuple(y1),
                solver_state.pack(state1), ends)  # fmt: skip

    attempt_all = jax.vmap(attempt, in_axes=(0, 0, 0, 0, 0, 0, None))

    def step(slots: Slots, p: Params, numbers: Numbers, t1_floor) -> Slots:
        """One attempted step in every busy slot, and the online update of its metrics.

        Written for all slots at once (arrays of shape (W,) and (rows, W)): only diffrax's
        step and controller are `vmap`-ed, so XLA sees plain elementwise code here.
        """
        t1 = numbers.t1
        clock, counts = slots.clock, slots.counts
        running = counts[_PHASE] == RUNNING
        t_prev, t_next = clock[_T_PREV], clock[_T_NEXT]
        keep, t_prev_new, t_next_new, inv, y1, state1, ends = attempt_all(
            t_prev, t_next, tuple(clock[_INV]), tuple(slots.state[:4]),
            tuple(slots.state[4:]), p, numbers,
        )  # fmt: skip
        keep = keep & running
        # diffeqsolve's book-keeping: never past t1; within 100 ULP of it, onto it.
        t_prev_new = jnp.minimum(t_prev_new, t1)
        clipped = jnp.where(keep, t1, t_prev_new + 0.5 * (t1 - t_prev_new))
        t_next_new = jnp.where(t_next_new > t1_floor, clipped, t_next_new)
        ends = jnp.stack([jnp.stack(e) for e in ends])  # (x v z p2, y0 y1 k0 k1, W)

        # The end of the stroke on this step: the root of x(t) − limit on the interpolant.
        limit = numbers.stop_fraction * cylinder.stroke(p)
        x0, x1 = ends[0, 0], ends[0, 1]
        crossed = keep & (x0 - limit <= 0) & (x1 - limit > 0)
        s = _event_root(*ends[0], limit)
        t_event = t_prev + s * (t_next - t_prev)
        y_point = jnp.where(crossed, _interpolant(s, *(ends[:, j] for j in range(4))),
                            ends[:, 1])  # fmt: skip
        t_point = jnp.where(crossed, t_event, t_next)
        # Materialized once: XLA would otherwise fuse the root find into each consumer
        # below and repeat it for every element of theirs (measured: 2× a step's cost).
        point = jax.lax.optimization_barrier(jnp.concatenate([t_point[None], y_point]))
        t_point, y_point = point[0], point[1:]

        # Online metrics, on the accepted point.
        last, tr, fl = slots.last, slots.tracks, slots.flags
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
        first = keep & (crossed_gate == 0) & (y_point[0] >= level) & (level > 0)
        bracket = jnp.stack([last[0], last[1], last[2], t_point, y_point[0], y_point[1]])
        gates = tr[tracks["gates"]].reshape(levels, 6, width)
        new_tracks["gates"] = jnp.where(first[:, None], bracket, gates).reshape(-1, width)
        new_flags["crossed"] = jnp.where(first, 1.0, crossed_gate)
        v_point = y_point[1]
        tail = keep & (t_point >= metrics_mod.SETTLED_TAIL * t1)
        tail_max, tail_min = fl[flags["tail_max"]][0], fl[flags["tail_min"]][0]
        new_flags["tail_max"] = jnp.where(tail, jnp.maximum(tail_max, v_point), tail_max)
        new_flags["tail_min"] = jnp.where(tail, jnp.minimum(tail_min, v_point), tail_min)
        finite = jnp.all(jnp.isfinite(point), axis=0)
        nonfinite = jnp.where(keep & ~finite, 1.0, fl[flags["nonfinite"]][0])
        new_flags["nonfinite"] = nonfinite

        steps = counts[_STEPS] + running
        accepted = counts[_ACCEPTED] + keep
        t_prev_new = jnp.where(crossed, t_event, t_prev_new)
        done_ok = running & (t_prev_new >= t1)
        done_budget = running & ~done_ok & ~crossed & (steps >= max_steps)
        status = jnp.select(
            [crossed, done_budget, nonfinite > 0],
            [Status.END_OF_STROKE, Status.MAX_STEPS, Status.NONFINITE],
            default=Status.OK,
        )
        ending = crossed | done_ok | done_budget
        new_flags["status"] = jnp.where(ending, status.astype(jnp.float64),
                                        fl[flags["status"]][0])  # fmt: skip
        if not track_tangents:
            new_tracks = jax.lax.stop_gradient(new_tracks)
        # The point's column in the history (max_steps: none, dropped by the scatter).
        column = jnp.where(keep, accepted - 1, max_steps)
        recorded = jnp.stack([t_point, v_point])
        if not history_tangents:
            recorded = jax.lax.stop_gradient(recorded)
        return Slots(
            params=slots.params,
            clock=jnp.concatenate([jnp.stack([jnp.where(running, t_prev_new, t_prev),
                                              jnp.where(running, t_next_new, t_next)]),
                                   jnp.where(running, jnp.stack(inv), clock[_INV])]),
            state=jnp.where(keep, jnp.stack(y1 + state1), slots.state),
            last=jnp.where(keep, point, last),
            tracks=jnp.concatenate([new_tracks[name] for name in tracks.rows]),
            flags=jnp.concatenate([jnp.atleast_2d(new_flags[name]) for name in flags.rows]),
            counts=jnp.stack([jnp.where(ending, DONE, counts[_PHASE]), steps,
                              accepted]).astype(jnp.int32),
            member=slots.member,
            history=slots.history.at[:, jnp.arange(width), column].set(recorded, mode="drop"),
        )  # fmt: skip

    def finalize_lanes(slots: Slots, index, delta, numbers: Numbers):
        """The metrics of the ended members in the slots `index` (lanes: the last axis):
        rows in the order of `output_columns`, without the derivatives."""
        take = lambda m: m[:, index]  # noqa: E731
        p = _params(take(slots.params) + delta[:, None])
        last, tr, fl, counts = (take(m) for m in (slots.last, slots.tracks, slots.flags,
                                                   slots.counts))  # fmt: skip
        status = fl[flags["status"]][0].astype(jnp.int32)
        t_end, y_end = last[0], tuple(last[1:])
        v_end = y_end[1]
        # t_settle over the points 0 (rest), 1..accepted, the later columns held at the end.
        real = jnp.arange(max_steps + 1) <= counts[_ACCEPTED][:, None]
        rest = jnp.zeros((lanes, 1))
        history_t, history_v = slots.history[0, index], slots.history[1, index]
        ts = jnp.where(real, jnp.concatenate([rest, history_t], axis=1), t_end[:, None])
        vs = jnp.where(real, jnp.concatenate([rest, history_v], axis=1), v_end[:, None])

        def peak(tag, c):
            top, before, after = (tr[tracks[tag + part]] for part in ("_top", "_before", "_after"))
            rate = lambda q: cylinder.rates(tuple(q[1:]), p, model)[c - 1]  # noqa: E731
            use_after = metrics_mod.peak_interval(rate(top), top[0] > 0)
            lo = jnp.where(use_after, top, before)
            hi = jnp.where(use_after, after, top)
            return metrics_mod.refined_peak(lo[0], lo[c], rate(lo), hi[0], hi[c], rate(hi),
                                            top[c])  # fmt: skip

        v_peak, t_peak = peak("v", _V)
        p2_peak, _ = peak("p", _P2)
        bracket = jnp.moveaxis(tr[tracks["gates"]].reshape(levels, 6, lanes), 1, 0)
        level = numbers.gates.reshape(-1, 1)
        crossings = jnp.where(fl[flags["crossed"]] > 0,
                              metrics_mod.crossing_time(*bracket, level), jnp.nan)  # fmt: skip
        out = metrics_mod.outputs(
            status, t_end, y_end, p, model,
            is_settled=metrics_mod.settled(fl[flags["tail_max"]][0], fl[flags["tail_min"]][0],
                                           v_end),
            v_peak=v_peak, t_peak=t_peak, p2_peak=p2_peak,
            t_settle=jax.vmap(metrics_mod.settle_time)(ts, vs, v_end),
            gate_times=[(crossings[2 * i], crossings[2 * i + 1])
                        for i in range(structure.n_gates)],
            gates=numbers.gates,
        )  # fmt: skip
        out["status"] = status
        out["num_steps"] = counts[_STEPS]
        return jnp.stack([jnp.asarray(out[name], dtype=jnp.float64) for name in out])

    def finalize(slots: Slots, finished: Finished, delta, numbers: Numbers):
        """Write up to `lanes` ended members to `finished`; their slots become idle."""
        done = slots.counts[_PHASE] == DONE
        (index,) = jnp.nonzero(done, size=lanes, fill_value=0)
        valid = jnp.arange(lanes) < jnp.sum(done)
        values = finalize_lanes(slots, index, delta, numbers)
        position = jnp.where(valid, finished.count + jnp.cumsum(valid) - 1,
                             finished.member.shape[0])  # fmt: skip
        freed = jnp.zeros(width, bool).at[index].max(valid)
        finished = finished._replace(
            values=finished.values.at[:, position].set(values, mode="drop"),
            member=finished.member.at[position].set(slots.member[index], mode="drop"),
            count=finished.count + jnp.sum(valid),
        )
        counts = slots.counts.at[_PHASE].set(jnp.where(freed, IDLE, slots.counts[_PHASE]))
        return slots._replace(counts=counts), finished

    fresh_flags = np.zeros((flags.size, 1))
    fresh_flags[flags["tail_max"]] = -np.inf
    fresh_flags[flags["tail_min"]] = np.inf

    def load(slots: Slots, queue: Queue, prepared, loaded):
        """Fill the idle slots with the next members of the queue."""
        idle = slots.counts[_PHASE] == IDLE
        index = loaded + jnp.cumsum(idle) - 1
        take = idle & (index < queue.length)
        index = jnp.clip(index, 0, queue.member.shape[0] - 1)
        t_next, state = prepared
        zeros = lambda rows: jnp.zeros((rows, width))  # noqa: E731
        clock = jnp.concatenate([zeros(1), t_next[None, index], jnp.ones((2, width))])
        start = jnp.concatenate([zeros(4), state[:, index]])
        counts = jnp.zeros((3, width), jnp.int32).at[_PHASE].set(RUNNING)
        slots = Slots(
            params=jnp.where(take, queue.params[:, index], slots.params),
            clock=jnp.where(take, clock, slots.clock),
            state=jnp.where(take, start, slots.state),
            last=jnp.where(take, 0.0, slots.last),
            tracks=jnp.where(take, 0.0, slots.tracks),
            flags=jnp.where(take, fresh_flags, slots.flags),
            counts=jnp.where(take, counts, slots.counts),
            member=jnp.where(take, queue.member[index], slots.member),
            history=slots.history,
        )
        return slots, loaded + jnp.sum(take)

    def run(slots: Slots, queue: Queue, numbers: Numbers, drain, delta=None):
        delta = jnp.zeros(N_PARAMS) if delta is None else delta
        queue_p = _params(queue.params + delta[:, None])
        t_next, state = jax.vmap(prepare, in_axes=(0, None), out_axes=(0, 0))(queue_p, numbers)
        prepared = (t_next, jnp.stack(state))
        t1_floor = numbers.t1
        for _ in range(100):  # diffeqsolve rounds a step end within 100 ULP of t1 onto t1
            t1_floor = eqxi.prevbefore(t1_floor)
        size = queue.member.shape[0] + width
        rows = len(metric_names(structure)) + 2
        finished = Finished(
            values=jnp.full((rows, size), jnp.nan), member=jnp.full(size, -1, jnp.int64),
            count=jnp.zeros((), jnp.int64), iterations=jnp.zeros((), jnp.int64),
            member_steps=jnp.zeros((), jnp.int64),
        )  # fmt: skip

        def body(carry):
            slots, finished, loaded = carry

            def inner(_, carry):
                slots, busy = carry
                busy = busy + jnp.sum(slots.counts[_PHASE] == RUNNING)
                p = _params(slots.params + delta[:, None])
                return step(slots, p, numbers, t1_floor), busy

            slots, busy = jax.lax.fori_loop(0, layout.inner, inner,
                                            (slots, jnp.zeros((), jnp.int64)))  # fmt: skip
            slots, finished = finalize(slots, finished, delta, numbers)
            slots, loaded = load(slots, queue, prepared, loaded)
            finished = finished._replace(iterations=finished.iterations + layout.inner,
                                         member_steps=finished.member_steps + busy)  # fmt: skip
            return slots, finished, loaded

        def more(carry):
            slots, _, loaded = carry
            return (loaded < queue.length) | (drain & jnp.any(slots.counts[_PHASE] != IDLE))

        slots, loaded = load(slots, queue, prepared, jnp.zeros((), jnp.int64))
        slots, finished, _ = jax.lax.while_loop(more, body, (slots, finished, loaded))
        return slots, finished

    return run


def _differentiable(layout: Layout) -> tuple[str, ...]:
    """The fields of `Slots` whose tangents the requested derivatives need."""
    metrics = layout.sensitivity[0]
    fields = ["state", "last"]
    if any(m in _NEED_TRACKS or m.startswith(("t_gate", "v_gate")) for m in metrics):
        fields.append("tracks")
    if any(m in _NEED_HISTORY for m in metrics):
        fields.append("history")
    return tuple(fields)


def with_tangents(run, layout: Layout):
    """`run` with forward-mode derivatives of the requested metrics with respect to each
    member's own `wrt` parameters, pushed through the same loop (`jax.jvp`, batched over
    the parameters). Members do not interact (a slot's arithmetic is its own), so one
    tangent direction per parameter, the same for every slot, serves every member at once;
    it enters as the tangent of `delta`, so no slot carries the parameters' tangents.

    The slots' tangents (`zero_tangents` to start) are part of the state between calls.
    Call it as `fn(slots, tangents, queue, numbers, drain)` → (slots, tangents, finished),
    the derivative rows appended to `finished.values` (see `output_columns`).
    """
    metrics, wrt = layout.sensitivity
    names = metric_names(layout.structure) + ("status", "num_steps")
    rows = np.asarray([names.index(m) for m in metrics])
    basis = np.zeros((len(wrt), N_PARAMS))
    for j, name in enumerate(wrt):
        basis[j, ALL_NAMES.index(name)] = 1.0
    fields = _differentiable(layout)

    def fn(slots: Slots, tangents, queue: Queue, numbers: Numbers, drain):
        def primal(floats, delta):
            state, finished = run(slots._replace(**floats), queue, numbers, drain, delta)
            out = {name: getattr(state, name) for name in fields}
            return (out, finished.values[rows]), (state, finished)

        def one_direction(state_tangent, direction):
            floats = {name: getattr(slots, name) for name in fields}
            _, (state_out, values_out), aux = jax.jvp(
                primal, (floats, jnp.zeros(N_PARAMS)), (state_tangent, direction), has_aux=True
            )
            return aux, state_out, values_out

        aux, tangents, derivatives = jax.vmap(one_direction, out_axes=(None, 0, 0))(
            tangents, jnp.asarray(basis)
        )
        state, finished = aux
        # (wrt, metrics, size) → rows in the order (metric, parameter) of `output_columns`.
        derivatives = jnp.swapaxes(derivatives, 0, 1).reshape(len(rows) * len(wrt), -1)
        values = jnp.concatenate([finished.values, derivatives])
        return state, tangents, finished._replace(values=values)

    return fn


def zero_tangents(slots: Slots, layout: Layout) -> dict:
    """Tangents of a loop state with no member in it, one per `wrt` parameter."""
    count = len(layout.sensitivity[1])
    return {name: np.zeros((count, *getattr(slots, name).shape))
            for name in _differentiable(layout)}  # fmt: skip


_solvers: dict = {}


def solver(layout: Layout):
    """The compiled loop of `layout`, once per process (and exported for the next one):
    `fn(slots, queue, numbers, drain)` → (slots, finished), or, with `layout.sensitivity`,
    `fn(slots, tangents, queue, numbers, drain)` → (slots, tangents, finished). The numbers
    (t1, tolerances, gate positions...) are inputs: one compile serves every value."""
    if layout not in _solvers:
        from ..compiled import exported, register_namedtuples

        register_namedtuples(Slots, Queue, Finished)
        slots = jax.tree.map(_spec, empty_slots(layout))
        queue = Queue(jax.ShapeDtypeStruct((N_PARAMS, layout.queue), jnp.float64),
                      jax.ShapeDtypeStruct((layout.queue,), jnp.int64),
                      jax.ShapeDtypeStruct((), jnp.int64))  # fmt: skip
        numbers = SolverSettings(gates=((0.5, 1.0),) * layout.structure.n_gates).numbers()
        drain = jax.ShapeDtypeStruct((), jnp.bool_)
        if layout.sensitivity is None:
            example = (slots, queue, numbers.example(), drain)
        else:
            tangents = jax.tree.map(_spec, zero_tangents(empty_slots(layout), layout))
            example = (slots, tangents, queue, numbers.example(), drain)

        def trace():  # only where the loop is not exported already
            run = build(layout)
            if layout.sensitivity is None:
                return run
            from .solve import LINEAR_SOLVERS, stage_tangents_by

            fn = with_tangents(run, layout)
            # diffrax's implicit stages: tangents by the Newton iterations' own solver.
            linear = LINEAR_SOLVERS[layout.structure.linear_solver]()

            def traced(*args):
                with stage_tangents_by(linear):
                    return fn(*args)

            return traced

        _solvers[layout] = exported("slots", trace, example, layout)
    return _solvers[layout]


def _spec(x) -> jax.ShapeDtypeStruct:
    return jax.ShapeDtypeStruct(x.shape, x.dtype)
