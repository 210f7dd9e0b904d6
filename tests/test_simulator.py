"""The ODE against its independent references: the exact steady state and SciPy Radau."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import minimize_scalar

import lugre_jax as lj
from lugre_jax.model import cylinder
from lugre_jax.model.reference import solve_reference
from lugre_jax.model.steady import steady_state
from lugre_jax.solver.batch import run_batch, stack


def test_plateau_matches_steady_state(spread_batch):
    members, params, metrics = spread_batch
    exact = np.asarray(jax.vmap(lambda p: steady_state(p).v)(params))
    assert np.all(metrics["status"] == lj.Status.OK)
    assert np.all(metrics["settled"])
    rel = np.abs(metrics["v_plateau"] / exact - 1)
    # The bound at default tolerances (rtol = atol = 1e-6 on scaled states).
    assert rel.max() < 2e-5, rel
    # And the plateau pressure is the orifice's (A2·v/C)².
    p2_exact = np.asarray(jax.vmap(lambda p: steady_state(p).p2)(params))
    assert np.abs(metrics["p2_plateau"] / p2_exact - 1).max() < 5e-5


def test_plateau_independent_of_stiffness_parameters(spread_batch, default_settings):
    # E, sigma0, sigma1 and V0 shape the transient only; the plateau must not move.
    members, _, metrics = spread_batch
    changed = dict(members)
    changed["E"] = members["E"][::-1]
    changed["sigma0"] = members["sigma0"][::-1]
    changed["sigma1"] = members["sigma1"][::-1]
    changed["V0"] = np.full(len(members["m"]), 0.8 * lj.Params().V0)
    other = run_batch(stack(changed), default_settings)
    assert np.abs(np.asarray(other["v_plateau"]) / metrics["v_plateau"] - 1).max() < 2e-5


@pytest.fixture(scope="module")
def radau_cases(table1):
    """Table 1 and a low-E, heavy member: JAX at tight tolerance vs Radau at rtol 1e-10."""
    cases = {"table1": table1, "soft_heavy": table1.replace(m=115.0, E=4e7, C=0.3e-6)}
    out = {}
    for name, params in cases.items():
        result = lj.simulate(params, t1=1.0, rtol=1e-9, atol=1e-9, n_save=1001)
        ref = solve_reference(params, 1.0, rtol=1e-10, atol=1e-10, dense_output=True)
        assert ref.success
        out[name] = (params, result, ref)
    return out


@pytest.mark.parametrize("case", ["table1", "soft_heavy"])
def test_trajectory_matches_radau(radau_cases, case):
    params, result, ref = radau_cases[case]
    t = result.trajectory["t"]
    y_ref = ref.sol(t)
    v_err = np.abs(result.trajectory["v"] - y_ref[1]).max()
    # Both solvers are converged to ~1e-9 relative of the 0.1 m/s scale.
    assert v_err < 1e-7 * 0.1 * 10, v_err
    p2_err = np.abs(result.trajectory["p2"] - y_ref[3]).max() / np.abs(y_ref[3]).max()
    assert p2_err < 1e-6


@pytest.mark.parametrize("case", ["table1", "soft_heavy"])
def test_peak_matches_radau(radau_cases, case):
    params, result, ref = radau_cases[case]
    # The reference peak located on Radau's dense output, independently of the sampling.
    t_guess = result.trajectory["t"][np.argmax(result.trajectory["v"])]
    best = minimize_scalar(
        lambda t: -ref.sol(t)[1],
        bounds=(t_guess - 2e-3, t_guess + 2e-3),
        method="bounded",
        options={"xatol": 1e-9},
    )
    # Metrics come from the solver's steps, the peak refined on the step's Hermite
    # interpolant: ~1e-5 s and 1e-6 relative.
    assert abs(result.metrics["t_peak"] - best.x) < 2e-5
    assert abs(result.metrics["v_peak"] / -best.fun - 1) < 1e-5


def test_default_tolerances_close_to_radau(table1):
    result = lj.simulate(table1, t1=1.0, n_save=1001)
    ref = solve_reference(table1, 1.0, rtol=1e-10, atol=1e-10, t_eval=result.trajectory["t"])
    # rtol = 1e-6: errors of order 1e-6·(0.1 m/s scale) accumulated over the transient.
    assert np.abs(result.trajectory["v"] - ref.y[1]).max() < 5e-6


@pytest.mark.parametrize("factor", [0.1, 10.0])
def test_regularization_does_not_move_the_plateau(table1, factor):
    base = lj.simulate(table1, rtol=1e-9, atol=1e-9).metrics
    changed = table1.replace(v_reg=table1.v_reg * factor, p_reg=table1.p_reg * factor)
    other = lj.simulate(changed, rtol=1e-9, atol=1e-9).metrics
    assert abs(other["v_plateau"] / base["v_plateau"] - 1) < 1e-6
    # The transient barely depends on it either.
    assert abs(other["v_peak"] / base["v_peak"] - 1) < 1e-4
    # The unregularized oracle agrees with both.
    assert abs(other["v_plateau"] / float(steady_state(table1).v) - 1) < 1e-6


def test_rates_and_jacobian_finite_at_rest(table1):
    p = jax.tree.map(jnp.asarray, table1)
    y0 = (jnp.zeros(()),) * 4
    jac_y = jax.jacfwd(cylinder.rates, argnums=0)(y0, p)
    jac_p = jax.jacfwd(cylinder.rates, argnums=1)(y0, p)
    for leaf in jax.tree.leaves((jac_y, jac_p)):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # Reverse mode too (a NaN could hide in an untaken branch's cotangent).
    grad = jax.grad(lambda p: sum(cylinder.rates(y0, p)))(p)
    assert all(np.isfinite(float(leaf)) for leaf in jax.tree.leaves(grad))


def test_bristle_deflection_bounded(spread_batch):
    # LuGre: |z| <= Fs/sigma0 from rest (Canudas de Wit et al. 1995, property 1).
    members, params, _ = spread_batch
    for i in range(3):
        p = jax.tree.map(lambda x, i=i: x[i], params)
        traj = lj.simulate(p).trajectory
        assert np.abs(traj["z"]).max() <= float(p.Fs) / float(p.sigma0) * (1 + 1e-9)


def test_end_of_stroke_ends_cleanly(table1):
    # A heavy load through a wide throttle reaches the end of the stroke before t1, long
    # after its velocity settled: it keeps its plateau, the exact steady state's.
    params = table1.replace(m=120.0, C=0.45e-6)
    result = lj.simulate(params, t1=4.0)
    m = result.metrics
    assert m["status"] == "end_of_stroke"
    stroke = float(cylinder.stroke(params))
    assert m["x_end"] == pytest.approx(0.95 * stroke, rel=1e-8)
    assert m["v_plateau"] == pytest.approx(float(steady_state(params).v), rel=1e-6)
    assert np.isfinite(m["v_peak"])
    assert m["t_end"] < 4.0
    assert np.all(np.isfinite(result.trajectory["v"]))
    assert result.trajectory["t"].max() <= m["t_end"]


def test_failed_member_does_not_poison_batch(default_settings):
    # A max_steps too small for the stiffest member: that member fails alone.
    members = {"E": np.array([1e8, 1e8, 3e7]), "m": np.array([82.0, 60.0, 120.0])}
    settings = lj.SolverSettings(t1=2.0, max_steps=1300)
    out = {k: np.asarray(v) for k, v in run_batch(stack(members), settings).items()}
    good = run_batch(stack({k: v[:2] for k, v in members.items()}), default_settings)
    assert list(out["status"][:2]) == [lj.Status.OK, lj.Status.OK]
    assert out["status"][2] == lj.Status.MAX_STEPS
    assert np.isnan(out["v_plateau"][2]) and np.isnan(out["v_peak"][2])
    np.testing.assert_allclose(out["v_plateau"][:2], np.asarray(good["v_plateau"]), rtol=1e-12)
