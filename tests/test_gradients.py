"""Autodiff through the stiff solve: finite, and equal to exact or finite-difference values."""


import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax.model.params import PARAM_NAMES
from lugre_jax.model.steady import elasticities
from lugre_jax.solver.batch import stack
from lugre_jax.solver.sensitivity import run_batch_with_jacobian

ABSENT_FROM_STEADY_STATE = ("E", "sigma0", "sigma1", "V0")
METRICS = ("v_plateau", "v_peak", "p2_peak", "t_gate0")
# Tight tolerances and a settled horizon: the derivatives of the discretization then equal
# the exact ones to well below the 1e-4 the issue asks for.
SETTINGS = lj.SolverSettings(t1=2.5, rtol=1e-8, atol=1e-8, gates=((0.04, 0.08),))
MEMBERS = {"m": np.array([82.0, 110.0]), "C": np.array([0.337e-6, 0.3e-6]),
           "E": np.array([1e8, 4e8]), "sigma0": np.array([5e6, 3e5])}  # fmt: skip


@pytest.fixture(scope="module")
def jacobian():
    params = stack(MEMBERS)
    out = run_batch_with_jacobian(params, SETTINGS, METRICS, PARAM_NAMES)
    return params, {k: np.asarray(v) for k, v in out.items()}


def test_gradients_finite(jacobian):
    _, out = jacobian
    for key, value in out.items():
        if key.startswith(("d_", "e_")):
            assert np.all(np.isfinite(value)), key


@pytest.mark.parametrize("name", PARAM_NAMES)
def test_plateau_elasticity_matches_implicit_function_theorem(jacobian, name):
    params, out = jacobian
    exact = jax.vmap(lambda p: elasticities(p, PARAM_NAMES))(params)
    np.testing.assert_allclose(out[f"e_v_plateau_{name}"], np.asarray(exact[name]), atol=1e-4)
    if name in ABSENT_FROM_STEADY_STATE:
        assert np.all(np.abs(out[f"e_v_plateau_{name}"]) < 1e-4)


@pytest.mark.parametrize("name", ["m", "C", "E", "sigma0", "Fs"])
def test_transient_derivatives_match_central_differences(jacobian, name):
    params, out = jacobian
    from lugre_jax.solver.batch import run_batch

    base = np.asarray(getattr(params, name))
    h = 1e-4 * base
    up = run_batch(params.replace(**{name: jnp.asarray(base + h)}), SETTINGS)
    down = run_batch(params.replace(**{name: jnp.asarray(base - h)}), SETTINGS)
    for metric in ("v_peak", "p2_peak", "t_gate0"):
        fd = (np.asarray(up[metric]) - np.asarray(down[metric])) / (2 * h)
        ad = out[f"d_{metric}_d_{name}"]
        # In elasticity units, so one tolerance fits every pair: the step-size decisions
        # differ between the perturbed solves (FD noise ~1e-5 at rtol 1e-8).
        scale = base / np.asarray(out[metric])
        np.testing.assert_allclose(ad * scale, fd * scale, atol=3e-3, err_msg=metric)


def test_no_nan_gradients_over_four_parameter_corners():
    # Corners of the four-parameter ranges, at sweep-like settings (Kvaerno3, rtol 1e-6).
    corners = np.array(np.meshgrid([40.0, 120.0], [0.25e-6, 0.45e-6], [3e7, 1e9], [1e5, 1e7]))
    members = dict(zip(["m", "C", "E", "sigma0"], corners.reshape(4, -1), strict=True))
    settings = lj.SolverSettings(t1=1.5, solver="Kvaerno3", n_save=301)
    out = run_batch_with_jacobian(stack(members), settings, ("v_plateau", "v_peak", "p2_peak"),
                                  ("m", "C", "E", "sigma0"))  # fmt: skip
    assert np.all(np.asarray(out["status"]) == lj.Status.OK)
    for key, value in out.items():
        if key.startswith("d_"):
            assert np.all(np.isfinite(np.asarray(value))), key


