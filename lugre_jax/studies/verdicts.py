"""What a design study may honestly claim of its result: which variables ended at a bound
(and whether the objective still improves beyond it), and whether a chance constraint is
met with confidence or only in estimate.

Plain numbers in, plain data out: every study (calibrate, target, robust) states its
verdicts with these, in design.json and in its report and terminal summary.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

# A variable within this fraction of its box (in log where the bounds are positive, as the
# studies scale them) of a bound ends there: the logistic map of calibrate and target
# approaches a bound without reaching it, SLSQP lands on it exactly.
AT_BOUND = 1e-4
# Closer than this to a bound, with the objective still falling towards it, a variable
# presses against it: the logistic map's Levenberg-Marquardt steps shrink with its slope
# there and stall short of AT_BOUND (calibrate ends ~1 % of its box from the bound).
NEAR_BOUND = 0.02
MET = "met"
MET_IN_ESTIMATE = "met in estimate, not with 95 % confidence"
NOT_MET = "not met"


def _position(value: float, low: float, high: float) -> float:
    """Where `value` lies in [low, high], as a fraction of the box (log where low > 0)."""
    if low > 0:
        return math.log(value / low) / math.log(high / low)
    return (value - low) / (high - low)


def near_bounds(values: Mapping[str, float],
                bounds: Mapping[str, tuple[float, float]]) -> list[str]:  # fmt: skip
    """The variables of `values` within `NEAR_BOUND` of one of their `bounds`: those that
    `at_bounds` may flag, given their gradients."""
    return [name for name, value in values.items() if name in bounds
            and not NEAR_BOUND < _position(value, *bounds[name]) < 1 - NEAR_BOUND]  # fmt: skip


def at_bounds(values: Mapping[str, float], bounds: Mapping[str, tuple[float, float]],
              gradient: Mapping[str, float] | None = None,
              objective: str = "the objective") -> list[dict]:  # fmt: skip
    """The variables of `values` that end at one of their `bounds` (within `AT_BOUND` of
    it, or within `NEAR_BOUND` with the objective still falling towards it), each as
    {"name", "bound" ("lower"/"upper"), "value", "gradient" (d objective / d variable, or
    None), "still_improves" (whether the objective, minimised, still falls beyond the
    bound, or None without a gradient), "text"}."""
    out = []
    for name in near_bounds(values, bounds):
        value = values[name]
        where = _position(value, *bounds[name])
        side = "lower" if where < 0.5 else "upper"
        slope = None if gradient is None else gradient.get(name)
        improves = None
        if slope is not None and math.isfinite(slope):
            # Beyond the lower bound is the direction of a decreasing variable.
            improves = bool(slope > 0 if side == "lower" else slope < 0)
        on = min(where, 1 - where) <= AT_BOUND
        if not on and not improves:
            continue
        text = (f"{name} at its {side} bound" if on else
                f"{name} against its {side} bound ({min(where, 1 - where):.1%} of its range "
                "from it)")  # fmt: skip
        if improves is not None:
            way = "still falls" if improves else "rises"
            text += f", and {objective} {way} that way (d/d{name} = {slope:+.4g})"
            if improves:
                text += ": the optimum lies beyond it; widen the bound if that is physical"
        out.append({"name": name, "bound": side, "value": float(value),
                    "gradient": None if slope is None else float(slope),
                    "still_improves": improves, "text": text})  # fmt: skip
    return out


def bounds_note(flags: list[dict]) -> str:
    """One sentence of every flag of `at_bounds` ('' for none)."""
    return "; ".join(flag["text"] for flag in flags)


def chance(probability: float, interval, target: float) -> str:
    """The verdict on a chance constraint P(…) ≥ `target` from its estimate and its 95 %
    interval: `MET` where the whole interval clears the target, `MET_IN_ESTIMATE` where
    only the estimate does, `NOT_MET` otherwise."""
    if not (probability is not None and math.isfinite(probability)) or probability < target:
        return NOT_MET
    low = interval[0] if interval is not None else None
    if low is None or not math.isfinite(low) or low < target:
        return MET_IN_ESTIMATE
    return MET
