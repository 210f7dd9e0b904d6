"""What a design study may claim: variables at a bound with the sign of the gradient
there, chance constraints met with confidence or only in estimate; and where a time chart
gives the transient a panel of its own."""

import numpy as np
import pytest

from lugre_jax.studies import fan_charts, verdicts


@pytest.mark.parametrize(
    "value, gradient, side, improves",
    [(3e-4, 1023.0, "lower", True),  # robust_throttle: V0 at its lower bound, still falling
     (3e-4, -5.0, "lower", False),
     (1.2e-3, -2.0, "upper", True),
     (1.2e-3, 2.0, "upper", False)],
)  # fmt: skip
def test_a_variable_at_a_bound_is_flagged_with_its_gradients_sign(value, gradient, side,
                                                                 improves):  # fmt: skip
    bounds = {"V0": (3e-4, 1.2e-3), "C": (1.5e-7, 6e-7)}
    flags = verdicts.at_bounds({"V0": value, "C": 3e-7}, bounds, {"V0": gradient, "C": 0.5},
                               objective="the p95 of overshoot")
    (flag,) = flags  # C lies inside its bounds
    assert (flag["name"], flag["bound"], flag["still_improves"]) == ("V0", side, improves)
    assert flag["text"].startswith(f"V0 at its {side} bound, and the p95 of overshoot "
                                   + ("still falls" if improves else "rises") + " that way")
    assert f"{gradient:+.4g}" in flag["text"]


def test_bounds_are_judged_in_the_scaled_box():
    box = {"C": (1e-7, 1e-5)}  # log scaled: 1e-4 of the box is a factor 1.00046
    assert verdicts.at_bounds({"C": 1.0004e-7}, box)[0]["bound"] == "lower"
    assert verdicts.at_bounds({"C": 1.001e-7}, box) == []
    linear = {"x": (-1.0, 1.0)}
    assert verdicts.at_bounds({"x": 0.99999}, linear)[0]["still_improves"] is None
    assert verdicts.at_bounds({"x": 0.0}, linear) == []
    # 1 % of the range from a bound: flagged only while the objective still falls there.
    near = verdicts.at_bounds({"x": 0.98}, linear, {"x": -3.0})
    assert near[0]["text"].startswith("x against its upper bound (1.0% of its range from it)")
    assert verdicts.at_bounds({"x": 0.98}, linear, {"x": 3.0}) == []
    assert verdicts.at_bounds({"x": 0.98}, linear) == []
    assert verdicts.near_bounds({"x": 0.98, "y": 0.5}, {**linear, "y": (-1.0, 1.0)}) == ["x"]


@pytest.mark.parametrize(
    "p, interval, expected",
    [(0.904, [0.898, 0.910], verdicts.MET_IN_ESTIMATE),  # the robust_throttle
     (0.95, [0.93, 0.97], verdicts.MET),
     (0.9, [0.9, 0.91], verdicts.MET),
     (0.89, [0.88, 0.905], verdicts.NOT_MET),
     (float("nan"), [None, None], verdicts.NOT_MET)],
)  # fmt: skip
def test_a_chance_constraint_is_met_only_where_its_interval_clears(p, interval, expected):
    assert verdicts.chance(p, interval, 0.9) == expected
    assert verdicts.MET_IN_ESTIMATE == "met in estimate, not with 95 % confidence"


def test_a_short_transient_gets_a_panel_of_its_own():
    t = np.linspace(0.0, 2.0, 401)
    fast = 0.05 * (1 - np.exp(-t / 0.01)) * (1 + 0.5 * np.exp(-t / 0.01) * np.sin(t / 0.003))
    # Within 2 % of the final value after ~0.01·ln(1/0.02·1.5) ≈ 0.04-0.05 s: 2 % of 2 s.
    end = fan_charts.transient_end(t, fast)
    assert 0.02 < end < 0.08
    windows = fan_charts.time_windows(t, fast)
    assert windows == [(0.0, pytest.approx(2 * end)), (0.0, 2.0)]
    slow = 0.05 * (1 - np.exp(-t / 0.3))  # settles after ~1.2 s: one axis
    assert fan_charts.transient_end(t, slow) > 0.2 * 2.0
    assert fan_charts.time_windows(t, slow) == [(0.0, 2.0)]
    # Members that ended (NaN) do not count; a signal already flat has no transient.
    assert fan_charts.transient_end(t, np.full_like(t, 0.05)) == 0.0
    nan_tail = np.where(t < 1.0, fast, np.nan)
    assert fan_charts.transient_end(t, nan_tail) == end
