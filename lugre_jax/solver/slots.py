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
- `params` (17), `clock` (t_prev, t_next and the controller's two error norms: no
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

This module and `slots_compiled.py` are what a worker needs: the loop's state, its NumPy
constructors and its compiled function, loaded from disk where it was compiled before
(`compiled.py`) without importing equinox or diffrax. The traced loop itself is in
`slot_loop.py`, imported only where the loop must be traced.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from ..model.names import ALL_NAMES, DEFAULTS
from .columns import derivative_name, metric_names
from .saveat import PENDING, STATES, SaveAt
from .settings import FUSED_SOLVERS, Structure

if TYPE_CHECKING:
    import jax

IDLE, RUNNING, DONE = 0, 1, 2
N_PARAMS = len(ALL_NAMES)
PHASE, STEPS, ACCEPTED = 0, 1, 2  # rows of `Slots.counts`
T_PREV, T_NEXT, INV = 0, 1, slice(2, 4)  # rows of `Slots.clock`
POINT = 5  # a point: t, x, v, z, p2
# Metrics by the part of the state their derivatives need.
NEED_TRACKS = ("v_peak", "t_peak", "p2_peak")
NEED_HISTORY = ("t_settle",)


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static shape of a slot loop: a key of its compiled function.

    - `structure`: the solver settings' structure (`max_steps` sizes the history);
    - `width`: slots; `queue`: members per call; `lanes`: slots finalized at once (at
      most `width`; 32: at 256 slots more than 16 members often end within one round of
      `inner` steps, and the rest waited idle for the next, `benchmarks/engine_variants.py`);
    - `inner`: steps between two rounds of finalizing and refilling;
    - `sensitivity`: None, or (metrics, wrt) for derivative columns (forward mode);
    - `saveat`: None, or the trajectories saved on a time grid (`saveat.py`).
    """

    structure: Structure
    width: int = 256
    queue: int = 4096
    lanes: int = 32
    inner: int = 16
    sensitivity: tuple[tuple[str, ...], tuple[str, ...]] | None = None
    saveat: SaveAt | None = None


class RowBlocks:
    """Named row blocks of a state matrix."""

    def __init__(self, *blocks: tuple[str, int]):
        self.rows, offset = {}, 0
        for name, size in blocks:
            self.rows[name] = slice(offset, offset + size)
            offset += size
        self.size = offset

    def __getitem__(self, name: str) -> slice:
        return self.rows[name]


def track_rows(n_gates: int) -> RowBlocks:
    return RowBlocks(("v_top", POINT), ("v_before", POINT), ("v_after", POINT),
                 ("p_top", POINT), ("p_before", POINT), ("p_after", POINT),
                 ("gates", 6 * 2 * n_gates))  # fmt: skip


def flag_rows(n_gates: int) -> RowBlocks:
    return RowBlocks(("v_wait", 1), ("p_wait", 1), ("tail_max", 1), ("tail_min", 1),
                 ("nonfinite", 1), ("status", 1), ("crossed", 2 * n_gates))  # fmt: skip


class Slots(NamedTuple):
    """The loop state (see the module docstring); the last axis (W) is the slots'."""

    params: jax.Array  # (17, W) float64, in the order of `ALL_NAMES`
    clock: jax.Array  # (4, W) float64
    state: jax.Array  # (4 + S, W) float64
    last: jax.Array  # (5, W) float64
    tracks: jax.Array  # (30 + 12 G, W) float64
    flags: jax.Array  # (6 + 2 G, W) float64
    counts: jax.Array  # (3, W) int32: phase, steps, accepted steps
    member: jax.Array  # (W,) int64: the member's id (-1: none)
    history: jax.Array  # (2, W, max_steps) float64: t and v of each accepted point
    # With `Layout.saveat` (else None): the last accepted step (`saveat.PENDING` rows),
    # the next grid time to evaluate, and the states (x, v, z, p2) at the grid times.
    pending: jax.Array | None = None  # (PENDING, W) float64
    cursor: jax.Array | None = None  # (W,) int32
    grid: jax.Array | None = None  # (W, 4, G + per_iteration) float64: valid before cursor


class Queue(NamedTuple):
    """Members waiting for a slot: their parameters and ids (a fixed-size segment)."""

    params: jax.Array  # (17, Q) float64
    member: jax.Array  # (Q,) int64
    length: jax.Array  # () int64: how many of the Q are real


class Finished(NamedTuple):
    """The members that ended during a call, in the order they ended."""

    values: jax.Array  # (len(output_columns), Q + W) float64; the first `count` are real
    member: jax.Array  # (Q + W,) int64
    count: jax.Array  # () int64
    iterations: jax.Array  # () int64: loop iterations (each a step of every slot)
    member_steps: jax.Array  # () int64: steps attempted by busy slots
    # With `Layout.saveat`: (variables, G, Q + W) float64, the saved variables on the grid
    # of the members in `member`'s order (their tangents come back beside it).
    trajectories: jax.Array | None = None


def output_columns(layout: Layout) -> tuple[str, ...]:
    """The rows of `Finished.values`: the metrics, status, num_steps, then derivatives."""
    names = metric_names(layout.structure) + ("status", "num_steps")
    if layout.sensitivity is not None:
        metrics, wrt = layout.sensitivity
        names += tuple(derivative_name(m, p) for m in metrics for p in wrt)
    return names


def trajectory_rows(layout: Layout) -> tuple[str, ...]:
    """The rows of `Finished.trajectories`: the saved variables, then their derivatives
    (named as the table's derivative columns, variable by variable)."""
    saveat = layout.saveat
    names = saveat.variables
    if saveat.sensitivities:
        names += tuple(derivative_name(v, p) for v in saveat.variables
                       for p in layout.sensitivity[1])  # fmt: skip
    return names


def state_size(structure: Structure) -> int:
    """Leaves of the solver's state: a fused solver keeps f at the start of the step (one
    per state); others are asked (which imports diffrax)."""
    if structure.solver in FUSED_SOLVERS:  # with reuse, `fused.ReuseState`: f, J, 3 flags
        return 4 + (4 * 4 + 3 if structure.jacobian_reuse else 0)
    from .solver_state import SolverState

    return SolverState(structure).size


def _table1() -> np.ndarray:
    """Table 1's parameters in the order of `ALL_NAMES`."""
    return np.asarray([float(DEFAULTS[name]) for name in ALL_NAMES])


def empty_slots(layout: Layout) -> Slots:
    """Every slot idle (the parameters are Table 1's, so idle lanes compute finite values).

    NumPy arrays: made eagerly with `jnp`, each would be a small XLA computation that a
    fresh worker compiles or fetches from the cache before its first call."""
    w, structure = layout.width, layout.structure
    table1 = _table1()
    clock = np.zeros((4, w))
    clock[T_NEXT] = 1e-6
    clock[INV] = 1.0
    zeros = lambda rows: np.zeros((rows, w))  # noqa: E731
    return Slots(
        params=np.repeat(table1[:, None], w, axis=1),
        clock=clock,
        state=zeros(4 + state_size(structure)),
        last=zeros(POINT),
        tracks=zeros(track_rows(structure.n_gates).size),
        flags=zeros(flag_rows(structure.n_gates).size),
        counts=np.zeros((3, w), np.int32),
        member=np.full(w, -1, np.int64),
        history=np.zeros((2, w, structure.max_steps)),
        **empty_saved(layout),
    )


def empty_saved(layout: Layout) -> dict:
    """The trajectory fields of idle slots (none without `layout.saveat`)."""
    if layout.saveat is None:
        return {}
    w, saveat = layout.width, layout.saveat
    columns = saveat.n_times + saveat.per_iteration  # spare columns: `slot_loop.save_grid`
    return {"pending": np.zeros((PENDING, w)), "cursor": np.zeros(w, np.int32),
            "grid": np.full((w, len(STATES), columns), np.nan)}  # fmt: skip


def make_queue(columns: dict[str, np.ndarray], member: np.ndarray, layout: Layout) -> Queue:
    """A segment of the queue: `columns` (every name of `ALL_NAMES`, equal lengths ≤ Q)
    padded to Q with copies of the last member (valid parameters, never loaded)."""
    n, q = len(member), layout.queue
    if not 0 <= n <= q:
        raise ValueError(f"a queue segment holds at most {q} members, got {n}")
    params = np.tile(_table1()[:, None], (1, q))
    for i, name in enumerate(ALL_NAMES):
        if n:
            values = np.asarray(columns[name], dtype=np.float64)
            params[i, :n] = values
            params[i, n:] = values[-1]
    ids = np.full(q, -1, np.int64)
    ids[:n] = member
    return Queue(params, ids, np.asarray(n, np.int64))


def differentiable_fields(layout: Layout) -> tuple[str, ...]:
    """The fields of `Slots` whose tangents the requested derivatives need."""
    metrics = layout.sensitivity[0]
    fields = ["state", "last"]
    if any(m in NEED_TRACKS or m.startswith(("t_gate", "v_gate")) for m in metrics):
        fields.append("tracks")
    if any(m in NEED_HISTORY for m in metrics):
        fields.append("history")
    if layout.saveat is not None and layout.saveat.sensitivities:
        fields += ["pending", "grid"]
    return tuple(fields)


def zero_tangents(slots: Slots, layout: Layout) -> dict:
    """Tangents of a loop state with no member in it, one per `wrt` parameter."""
    count = len(layout.sensitivity[1])
    return {name: np.zeros((count, *getattr(slots, name).shape))
            for name in differentiable_fields(layout)}  # fmt: skip
