"""The valve that opens over t_open: the ramp, p2_peak against SciPy Radau on the NumPy
twin with the same ramp, d p2_peak/d t_open against central differences, bad input."""

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import lugre_jax as lj
from lugre_jax.cli import main
from lugre_jax.model.cylinder import flow, throttle, valve_opening
from lugre_jax.model.reference import solve_reference
from lugre_jax.solver.batch import run_batch, stack
from lugre_jax.solver.sensitivity import run_batch_with_jacobian

SETTINGS = lj.SolverSettings(t1=0.3, rtol=1e-8, atol=1e-8)


def test_the_ramp_is_a_c1_smoothstep_from_closed_to_open():
    t = jnp.linspace(-0.01, 0.03, 4001)
    _, s = valve_opening(t, 0.02)
    s = np.asarray(s)
    assert s[t <= 0].max() == 0.0 and s[t >= 0.02].min() == 1.0
    assert np.all(np.diff(s) >= 0)
    slope = np.diff(s) / np.diff(np.asarray(t))
    assert slope.max() == pytest.approx(1.5 / 0.02, rel=1e-3)  # s' = 6u(1-u)/t_open
    # C¹: the slope rises from 0 at the start (t = 0: index 1000) and falls back to 0 at
    # the end (t = 0.02: index 3000), no jump at either.
    assert slope[999] < 1e-9 and slope[3000] < 1e-9  # (the grid is not exact at 0)
    assert slope[1000] < 1e-2 * slope.max() and slope[2999] < 1e-2 * slope.max()
    p = lj.Params(t_open=0.02)
    assert float(throttle(p, 0.01)) == pytest.approx(0.5 * p.C, rel=1e-15)
    # Opened at once: C itself, whatever the time.
    assert float(throttle(lj.Params(), 0.0)) == lj.Params().C
    assert float(flow(2e5, lj.Params(), 1e-3)) == float(flow(2e5, lj.Params()))


@pytest.mark.parametrize("t_open", [0.005, 0.03])
def test_p2_peak_with_a_ramp_matches_radau(t_open):
    params = lj.Params(t_open=t_open)
    result = lj.simulate(params, t1=0.3, rtol=1e-10, atol=1e-10, n_save=3001)
    ref = solve_reference(params, 0.3, rtol=1e-11, atol=1e-11, dense_output=True)
    assert ref.success and result.metrics["status"] == "ok"
    t = result.trajectory["t"]
    guess = t[np.argmax(result.trajectory["p2"])]
    peak = minimize_scalar(lambda s: -ref.sol(s)[3], bounds=(guess - 2e-4, guess + 2e-4),
                           method="bounded", options={"xatol": 1e-12})  # fmt: skip
    # 1e-5: both solvers converged to ~1e-9; the peak refined on each one's interpolant.
    assert result.metrics["p2_peak"] == pytest.approx(-peak.fun, rel=1e-5)
    # The ramp lowers the peak: the oil is throttled less while the load accelerates.
    opened = lj.simulate(lj.Params(), t1=0.3, rtol=1e-10, atol=1e-10).metrics["p2_peak"]
    assert result.metrics["p2_peak"] != pytest.approx(opened, rel=1e-3)


def test_p2_peak_derivative_to_t_open_matches_central_differences():
    t_open = np.array([0.005, 0.02, 0.06])
    out = run_batch_with_jacobian(stack({"t_open": t_open}), SETTINGS,
                                  ("p2_peak", "v_peak"), ("t_open", "C"))  # fmt: skip
    h = 1e-4 * t_open
    up, down = (run_batch(stack({"t_open": t_open + s * h}), SETTINGS) for s in (1, -1))
    for metric in ("p2_peak", "v_peak"):
        fd = (np.asarray(up[metric]) - np.asarray(down[metric])) / (2 * h)
        ad = np.asarray(out[f"d_{metric}_d_t_open"])
        scale = t_open / np.asarray(out[metric])  # elasticity units, as test_gradients.py
        np.testing.assert_allclose(ad * scale, fd * scale, atol=1e-4, err_msg=metric)
        assert np.all(np.abs(ad * scale) > 1e-3)  # the valve's timing does move the peak


def test_a_negative_t_open_is_one_line_exit_2(capsys):
    with pytest.raises(lj.ParameterError, match="t_open must be non-negative"):
        lj.Params(t_open=-0.01)
    assert main(["simulate", "--set", "t_open=-0.01"]) == 2
    err = capsys.readouterr().err.strip()
    assert "t_open must be non-negative" in err and len(err.splitlines()) == 1
