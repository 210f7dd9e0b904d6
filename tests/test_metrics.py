"""t_settle: the metric's definition against a plain NumPy reading of it, and the slot
loop's form of it (read off a slot's step history) against the definition, bit for bit."""

import jax
import numpy as np

from lugre_jax.solver import metrics
from lugre_jax.solver.metrics import settle_time_of_history


def _reference(ts, vs, v_end):
    """The last exit from the ±2 % band, by a loop from the end (linear interpolation)."""
    band = metrics.SETTLE_BAND * abs(v_end)
    deviation = np.abs(vs - v_end)
    for k in range(len(ts) - 2, -1, -1):
        if deviation[k] > band:
            frac = (deviation[k] - band) / (deviation[k] - deviation[k + 1])
            return ts[k] + min(max(frac, 0.0), 1.0) * (ts[k + 1] - ts[k])
    return ts[0]


def _histories(lanes=48, columns=512, seed=1):
    """Random step histories (times increasing), with the edge cases: one accepted point,
    a full history, a history inside the band from its first point, a non-finite member."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.random((lanes, columns)), axis=1)
    v = 0.05 + 0.1 * rng.random((lanes, columns))
    accepted = rng.integers(1, columns, lanes)
    accepted[:3] = [1, columns, columns - 1]
    rows = np.arange(lanes)
    t_end, v_end = t[rows, accepted - 1], v[rows, accepted - 1]
    v[3, : accepted[3]] = v_end[3]
    v[4], v_end[4] = np.nan, np.nan
    return t, v, accepted, t_end, v_end


def _points(t, v, accepted, t_end, v_end):
    """What the chunked path holds: rest (0, 0), the accepted points, then the end held."""
    lanes, columns = t.shape
    real = np.arange(columns + 1)[None] <= accepted[:, None]
    rest = np.zeros((lanes, 1))
    ts = np.where(real, np.concatenate([rest, t], axis=1), t_end[:, None])
    vs = np.where(real, np.concatenate([rest, v], axis=1), v_end[:, None])
    return ts, vs


def test_settle_time_is_the_last_exit_from_the_band():
    t, v, accepted, t_end, v_end = _histories()
    ts, vs = _points(t, v, accepted, t_end, v_end)
    ours = np.asarray(jax.vmap(metrics.settle_time)(ts, vs, v_end))
    finite = np.isfinite(v_end)
    expected = np.array([_reference(a, b, c) for a, b, c in zip(ts, vs, v_end, strict=True)])
    np.testing.assert_allclose(ours[finite], expected[finite], rtol=1e-14)
    assert 0 < ours[3] <= t[3, 0]  # inside the band from the first step: the exit from rest
    assert ours[4] == 0.0  # non-finite: no exit


def test_slot_history_form_equals_the_definition_bit_for_bit():
    t, v, accepted, t_end, v_end = _histories()
    ts, vs = _points(t, v, accepted, t_end, v_end)
    definition = np.asarray(jax.vmap(metrics.settle_time)(ts, vs, v_end))
    ours = np.asarray(jax.vmap(settle_time_of_history)(t, v, accepted, t_end, v_end))
    np.testing.assert_array_equal(ours, definition)
