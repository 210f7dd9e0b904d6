"""Scalar outputs of a run, computed in JAX from the solver's steps.

The definitions live in the primitives below (a refined peak, a gate crossing, the settle
time), which every solve path uses: `compute` reduces a whole solution saved step by step
(`solve.py`, the chunked path), and `slot_loop.py` (and `gate_loop.py`, for gate times)
keeps online what each primitive needs while it steps. All of them are free of Python
control flow on values, so they `vmap` and differentiate with the solve (gradients of
`v_peak`, gate times, ...).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ..model import cylinder, friction
from ..model.params import Params
from ..model.steady import stability_metrics
from .settings import Numbers, Structure
from .status import Status

if TYPE_CHECKING:  # not at run time: `solve` imports diffrax, which a loaded export skips
    from .solve import RawSolution

SETTLE_BAND = 0.02  # t_settle: the last time v leaves a ±2% band around v_plateau
SETTLED_RTOL = 1e-4  # settled: v stays within 1e-4 relative of v(t1) over the last 10% of t1
SETTLED_TAIL = 0.9  # ... the last 10 %: points with t >= 0.9·t_end
# An end_of_stroke member keeps its plateau metrics when v entered the ±SETTLE_BAND band
# around v(t_end) for the last time within this fraction of its run: a transient that took
# t_settle to fall to 2 % has, if it decays at least exponentially, fallen by as much again
# (to ~4e-4) by t_end = 2·t_settle. Built from t_settle and t_end only, which both solve
# paths compute alike (the slot loop's `settled` tail is relative to t1, not t_end).
STROKE_PLATEAU_FRACTION = 0.5


def safe_div(num, den):
    """num/den with den == 0 replaced by 1 (so gradients stay finite where unused)."""
    return num / jnp.where(den == 0, 1.0, den)


def hermite(s, y0, y1, d0, d1):
    """Cubic Hermite interpolant on [0, 1] (d0, d1: derivatives times the interval)."""
    return ((2 * s**3 - 3 * s**2 + 1) * y0 + (s**3 - 2 * s**2 + s) * d0
            + (-2 * s**3 + 3 * s**2) * y1 + (s**3 - s**2) * d1)  # fmt: skip


def hermite_slope(s, y0, y1, d0, d1):
    return ((6 * s**2 - 6 * s) * y0 + (3 * s**2 - 4 * s + 1) * d0
            + (-6 * s**2 + 6 * s) * y1 + (3 * s**2 - 2 * s) * d1)  # fmt: skip


def refined_peak(t0, y0, rate0, t1, y1, rate1, top):
    """The maximum of a state component on the step interval [t0, t1] around its largest
    sampled value `top`: the zero of its derivative by linear interpolation of the rates
    at both ends, evaluated on the cubic Hermite interpolant. Returns (peak, its time)."""
    h = t1 - t0
    d0, d1 = rate0 * h, rate1 * h
    s = jnp.clip(safe_div(d0, d0 - d1), 0.0, 1.0)
    return jnp.maximum(hermite(s, y0, y1, d0, d1), top), t0 + s * h


def peak_interval(rate_top, has_before):
    """Which interval `refined_peak` refines: after the top where the component still
    rises there (or the top is the first point), else before it."""
    return (rate_top >= 0) | ~has_before


def crossing_time(t0, x0, v0, t1, x1, v1, level):
    """Time at which x reaches `level` on the step interval [t0, t1] where it does: the
    root of the cubic Hermite interpolant of x (dx/dt = v exactly), by Newton from the
    linear guess."""
    h = t1 - t0
    d0, d1 = v0 * h, v1 * h
    s = jnp.clip(safe_div(level - x0, x1 - x0), 0.0, 1.0)
    for _ in range(4):
        slope = hermite_slope(s, x0, x1, d0, d1)
        s = jnp.clip(s - safe_div(hermite(s, x0, x1, d0, d1) - level, slope), 0.0, 1.0)
    return t0 + s * h


def gate_time(crossed, bracket, level):
    """The time x reaches `level` (`crossing_time` on its step, `bracket` = (t0, x0, v0,
    t1, x1, v1)), NaN where it did not (`crossed` false): the time of a gate crossing
    found among the saved steps (`compute`) or kept online by a loop (`step.reaches_gate`)."""
    return jnp.where(crossed, crossing_time(*bracket, level), jnp.nan)


def settle_time(ts, vs, v_end):
    """The last time v leaves the ±`SETTLE_BAND` band around `v_end` (linear between the
    points `ts`, `vs`, whose entries after the end hold `v_end`); 0 if it never does."""
    band = settle_band(v_end)
    deviation = jnp.abs(vs - v_end)
    last = last_outside(deviation, band)
    k = jnp.clip(last, 0, ts.shape[-1] - 2)
    exit_time = band_exit(ts[k], ts[k + 1], deviation[k], deviation[k + 1], band)
    return jnp.where(last >= 0, exit_time, ts[0])


def settle_time_of_history(history_t, history_v, accepted, t_end, v_end):
    """`settle_time` of one member's points as the slot loop keeps them (rest at 0, then its
    `accepted` points: the first columns of its history, then (t_end, v_end) held), without
    building them: the deviation over the history's columns, the two points around the
    exit read alone. Equal to it bit for bit (tested); built, the points were half the cost
    of finalizing 16 slots (measured)."""
    band = settle_band(v_end)
    columns = history_v.shape[-1]
    deviation = jnp.where(jnp.arange(columns) < accepted, jnp.abs(history_v - v_end), 0.0)
    in_history = last_outside(deviation, band)  # column c is point c + 1
    last = jnp.where(in_history >= 0, in_history + 1, jnp.where(jnp.abs(v_end) > band, 0, -1))
    k = jnp.clip(last, 0, columns - 1)

    def point(j):
        c = jnp.clip(j - 1, 0, columns - 1)
        held = j - 1 >= accepted
        t = jnp.where(j == 0, 0.0, jnp.where(held, t_end, history_t[c]))
        v = jnp.where(j == 0, 0.0, jnp.where(held, v_end, history_v[c]))
        return t, jnp.abs(v - v_end)

    (t0, d0), (t1, d1) = point(k), point(k + 1)
    return jnp.where(last >= 0, band_exit(t0, t1, d0, d1, band), 0.0)


def settle_band(v_end):
    return SETTLE_BAND * jnp.abs(v_end)


def last_outside(deviation, band):
    """The last index where `deviation` exceeds `band`, -1 where none does (the maximum
    of the indices outside: a plain reduction, where an argmax over the reversed array
    cost twice as much)."""
    index = jnp.arange(deviation.shape[-1])
    return jnp.max(jnp.where(deviation > band, index, -1), axis=-1)


def band_exit(t0, t1, d0, d1, band):
    """Where the deviation, linear from d0 at t0 to d1 at t1, comes back to `band`."""
    return t0 + jnp.clip(safe_div(d0 - band, d0 - d1), 0.0, 1.0) * (t1 - t0)


def settled(v_max_tail, v_min_tail, v_end):
    """Whether v stayed within `SETTLED_RTOL` of `v_end` over the tail (its extremes there)."""
    drift = jnp.maximum(jnp.abs(v_max_tail - v_end), jnp.abs(v_min_tail - v_end))
    return drift <= SETTLED_RTOL * jnp.abs(v_end)


def plateau_reached(status, t_settle, t_end):
    """Whether a member's plateau metrics are valid: it reached t1 (`ok`), or it reached
    the end of the stroke after its velocity had settled (`STROKE_PLATEAU_FRACTION`)."""
    ended = (status == Status.END_OF_STROKE) & (t_settle <= STROKE_PLATEAU_FRACTION * t_end)
    return (status == Status.OK) | ended


def outputs(
    status, t_end, y_end, params: Params, model, *, is_settled, v_peak, t_peak, p2_peak,
    t_settle, gate_times, gates, stability_params: Params | None = None,
) -> dict[str, jax.Array]:
    """The metrics table row of one member from its reduced quantities; NaN where the
    status makes a metric meaningless (docs/model.md): a member that ended early keeps
    every value valid up to its end (peaks, the gates it passed, and the plateau where it
    had settled, `plateau_reached`). `stability_params`: the parameters the stability
    metrics are computed from (default `params`), for a caller that keeps the tangents
    of `params` out of them where their derivatives are not asked."""
    x_end, v_end, z_end, p2_end = y_end
    ok = status == Status.OK
    usable = ok | (status == Status.END_OF_STROKE)  # the trajectory itself is valid
    plateau = plateau_reached(status, t_settle, t_end)
    nan = jnp.nan
    out = {
        "v_plateau": jnp.where(plateau, v_end, nan),
        "settled": ok & is_settled,
        "v_peak": jnp.where(usable, v_peak, nan),
        "t_peak": jnp.where(usable, t_peak, nan),
        "p2_peak": jnp.where(usable, p2_peak, nan),
        "p2_plateau": jnp.where(plateau, p2_end, nan),
        "F_plateau": jnp.where(plateau, model.force(v_end, z_end, params), nan),
        "x_end": jnp.where(usable, x_end, nan),
        "t_end": t_end,
        "t_settle": jnp.where(plateau, t_settle, nan),
        # From the parameters alone (the exact plateau's stability at x = 0), whatever
        # the status: a member that judders and exhausts its steps has its margin too.
        **stability_metrics(params if stability_params is None else stability_params,
                            model.name),  # fmt: skip
    }
    for i, (upper, lower) in enumerate(gate_times):  # in table order: gates last
        travel = lower - upper
        out[f"t_gate{i}"] = jnp.where(usable, travel, nan)
        out[f"v_gate{i}"] = jnp.where(usable, (gates[i, 1] - gates[i, 0]) / travel, nan)
    return out


# --- the chunked path: reductions over a solution saved step by step -----------------------


def _rates_at(raw: RawSolution, params, model, index):
    y = tuple(c[index] for c in raw.step_ys)
    return cylinder.rates(y, params, model, raw.step_ts[index])


def _peak(raw: RawSolution, params, model, component: int):
    ts, values = raw.step_ts, raw.step_ys[component]
    n = values.shape[0]
    top = jnp.argmax(values)
    rate_top = _rates_at(raw, params, model, top)[component]
    i = jnp.clip(jnp.where(peak_interval(rate_top, top > 0), top, top - 1), 0, n - 2)
    rate = lambda j: _rates_at(raw, params, model, j)[component]  # noqa: E731
    return refined_peak(ts[i], values[i], rate(i), ts[i + 1], values[i + 1], rate(i + 1),
                        values[top])  # fmt: skip


def _crossing(raw: RawSolution, level):
    ts, xs, vs = raw.step_ts, raw.step_ys[0], raw.step_ys[1]
    above = xs >= level
    i = jnp.clip(jnp.argmax(above), 1, xs.shape[0] - 1)
    bracket = (ts[i - 1], xs[i - 1], vs[i - 1], ts[i], xs[i], vs[i])
    return gate_time(jnp.any(above) & (xs[0] < level), bracket, level)


def compute(
    raw: RawSolution, params: Params, structure: Structure, numbers: Numbers
) -> dict[str, jax.Array]:
    """Metrics of one member from its saved steps. Failed members get NaN."""
    model = friction.get(structure.friction)
    ts, v = raw.step_ts, raw.step_ys[1]
    v_end = raw.y_end[1]
    tail = ts >= SETTLED_TAIL * raw.t_end
    v_max = jnp.max(jnp.where(tail, v, -jnp.inf))
    v_min = jnp.min(jnp.where(tail, v, jnp.inf))
    v_peak, t_peak = _peak(raw, params, model, 1)
    p2_peak, _ = _peak(raw, params, model, 3)
    gates = numbers.gates
    out = outputs(
        raw.status, raw.t_end, raw.y_end, params, model,
        is_settled=settled(v_max, v_min, v_end), v_peak=v_peak, t_peak=t_peak,
        p2_peak=p2_peak, t_settle=settle_time(ts, v, v_end),
        gate_times=[(_crossing(raw, gates[i, 0]), _crossing(raw, gates[i, 1]))
                    for i in range(structure.n_gates)],
        gates=gates,
    )  # fmt: skip
    out["status"] = raw.status
    out["num_steps"] = raw.num_steps
    return out


def trajectory(raw: RawSolution, params: Params, structure: Structure) -> dict[str, jax.Array]:
    """The sampled trajectory with derived signals: t, x, v, a, z, p2, F, Q."""
    return {"t": raw.ts, **signals(raw.ys, params, friction.get(structure.friction), raw.ts)}


def signals(ys, params: Params, model, ts) -> dict[str, jax.Array]:
    """x, v, a, z, p2, F, Q of the states `ys` = (x, v, z, p2) at times `ts` (arrays of
    one shape, or `ts` broadcasting to it)."""
    x, v, z, p2 = ys
    _, dv, _, _ = cylinder.rates(ys, params, model, ts)
    return {"x": x, "v": v, "a": dv, "z": z, "p2": p2, "F": model.force(v, z, params),
            "Q": cylinder.flow(p2, params, ts)}  # fmt: skip
