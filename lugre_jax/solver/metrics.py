"""Scalar outputs of a run, computed in JAX from the solver's steps.

All reductions are free of Python control flow, so they `vmap` over a batch and
differentiate with the solve (gradients of `v_peak`, gate times, ...).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from ..model import cylinder, friction
from ..model.params import Params
from .settings import SolverSettings
from .status import Status

if TYPE_CHECKING:  # not at run time: `solve` imports diffrax, which a loaded export skips
    from .solve import RawSolution

SETTLE_BAND = 0.02  # t_settle: the last time v leaves a ±2% band around v_plateau
SETTLED_RTOL = 1e-4  # settled: v stays within 1e-4 relative of v(t1) over the last 10% of t1


def metric_names(settings: SolverSettings) -> tuple[str, ...]:
    """Names of the float/bool metrics, in table order (gates last)."""
    gates = tuple(name for i in range(len(settings.gates)) for name in (f"t_gate{i}", f"v_gate{i}"))
    return (
        "v_plateau", "settled", "v_peak", "t_peak", "p2_peak", "p2_plateau",
        "F_plateau", "x_end", "t_end", "t_settle",
    ) + gates  # fmt: skip


def _safe_div(num, den):
    """num/den with den == 0 replaced by 1 (so gradients stay finite where unused)."""
    return num / jnp.where(den == 0, 1.0, den)


def _hermite(s, y0, y1, d0, d1):
    """Cubic Hermite interpolant on [0, 1] (d0, d1: derivatives times the interval)."""
    return ((2 * s**3 - 3 * s**2 + 1) * y0 + (s**3 - 2 * s**2 + s) * d0
            + (-2 * s**3 + 3 * s**2) * y1 + (s**3 - s**2) * d1)  # fmt: skip


def _hermite_slope(s, y0, y1, d0, d1):
    return ((6 * s**2 - 6 * s) * y0 + (3 * s**2 - 4 * s + 1) * d0
            + (-6 * s**2 + 6 * s) * y1 + (3 * s**2 - 2 * s) * d1)  # fmt: skip


def _rates_at(raw: RawSolution, params, model, index):
    y = tuple(c[index] for c in raw.step_ys)
    return cylinder.rates(y, params, model)


def _refined_peak(raw: RawSolution, params, model, component: int):
    """Maximum of a state component over the run, refined between the solver's steps.

    On the step interval where the component's derivative changes sign, its zero is
    located by linear interpolation and the component evaluated there on the cubic
    Hermite interpolant through both ends (values and derivatives from the vector field).
    """
    ts, values = raw.step_ts, raw.step_ys[component]
    n = values.shape[0]
    top = jnp.argmax(values)
    rate_top = _rates_at(raw, params, model, top)[component]
    i = jnp.clip(jnp.where(rate_top >= 0, top, top - 1), 0, n - 2)
    h = ts[i + 1] - ts[i]
    d0 = _rates_at(raw, params, model, i)[component] * h
    d1 = _rates_at(raw, params, model, i + 1)[component] * h
    s = jnp.clip(_safe_div(d0, d0 - d1), 0.0, 1.0)
    peak = _hermite(s, values[i], values[i + 1], d0, d1)
    return jnp.maximum(peak, values[top]), ts[i] + s * h


def _crossing_time(raw: RawSolution, level):
    """First time x reaches `level`: on the step interval where it does, the root of the
    cubic Hermite interpolant of x (dx/dt = v exactly), by Newton from the linear guess.
    NaN if it never does."""
    ts, xs, vs = raw.step_ts, raw.step_ys[0], raw.step_ys[1]
    above = xs >= level
    i = jnp.clip(jnp.argmax(above), 1, xs.shape[0] - 1)
    h = ts[i] - ts[i - 1]
    x0, x1, d0, d1 = xs[i - 1], xs[i], vs[i - 1] * h, vs[i] * h
    s = jnp.clip(_safe_div(level - x0, x1 - x0), 0.0, 1.0)
    for _ in range(4):
        slope = _hermite_slope(s, x0, x1, d0, d1)
        s = jnp.clip(s - _safe_div(_hermite(s, x0, x1, d0, d1) - level, slope), 0.0, 1.0)
    t = ts[i - 1] + s * h
    return jnp.where(jnp.any(above) & (xs[0] < level), t, jnp.nan)


def compute(raw: RawSolution, params: Params, settings: SolverSettings) -> dict[str, jax.Array]:
    """Metrics of one member; see the README for definitions. Failed members get NaN."""
    model = friction.get(settings.friction)
    ts = raw.step_ts
    v = raw.step_ys[1]
    x_end, v_end, z_end, p2_end = raw.y_end

    tail = ts >= 0.9 * raw.t_end
    drift = jnp.max(jnp.where(tail, jnp.abs(v - v_end), 0.0))
    settled = drift <= SETTLED_RTOL * jnp.abs(v_end)

    # t_settle: where |v − v_end| last comes down through the band (linear between steps).
    band = SETTLE_BAND * jnp.abs(v_end)
    deviation = jnp.abs(v - v_end)
    outside = deviation > band
    k = jnp.clip(ts.shape[0] - 1 - jnp.argmax(outside[::-1]), 0, ts.shape[0] - 2)
    frac = jnp.clip(_safe_div(deviation[k] - band, deviation[k] - deviation[k + 1]), 0.0, 1.0)
    t_settle = jnp.where(jnp.any(outside), ts[k] + frac * (ts[k + 1] - ts[k]), ts[0])

    v_peak, t_peak = _refined_peak(raw, params, model, 1)
    p2_peak, _ = _refined_peak(raw, params, model, 3)

    ok = raw.status == Status.OK
    usable = ok | (raw.status == Status.END_OF_STROKE)  # the trajectory itself is valid
    nan = jnp.nan
    out = {
        "v_plateau": jnp.where(ok, v_end, nan),
        "settled": ok & settled,
        "v_peak": jnp.where(usable, v_peak, nan),
        "t_peak": jnp.where(usable, t_peak, nan),
        "p2_peak": jnp.where(usable, p2_peak, nan),
        "p2_plateau": jnp.where(ok, p2_end, nan),
        "F_plateau": jnp.where(ok, model.force(v_end, z_end, params), nan),
        "x_end": jnp.where(usable, x_end, nan),
        "t_end": raw.t_end,
        "t_settle": jnp.where(ok, t_settle, nan),
    }
    for i, (upper, lower) in enumerate(settings.gates):
        travel = _crossing_time(raw, lower) - _crossing_time(raw, upper)
        out[f"t_gate{i}"] = jnp.where(usable, travel, nan)
        out[f"v_gate{i}"] = jnp.where(usable, (lower - upper) / travel, nan)
    out["status"] = raw.status
    out["num_steps"] = raw.num_steps
    return out


def trajectory(raw: RawSolution, params: Params, settings: SolverSettings) -> dict[str, jax.Array]:
    """The sampled trajectory with derived signals: t, x, v, a, z, p2, F, Q."""
    model = friction.get(settings.friction)
    x, v, z, p2 = raw.ys
    _, dv, _, _ = cylinder.rates(raw.ys, params, model)
    return {
        "t": raw.ts,
        "x": x,
        "v": v,
        "a": dv,
        "z": z,
        "p2": p2,
        "F": model.force(v, z, params),
        "Q": cylinder.flow(p2, params),
    }
