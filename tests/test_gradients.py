"""Autodiff through the stiff solve: finite, and equal to exact or finite-difference values."""

import contextlib

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax.model import cylinder
from lugre_jax.model.params import PARAM_NAMES, Params
from lugre_jax.model.steady import elasticities
from lugre_jax.solver import solve
from lugre_jax.solver.batch import stack
from lugre_jax.solver.linsolve import CylinderSolve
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


def test_stage_tangents_equal_those_of_lineax_lu():
    """An implicit step's tangent, with its stages' tangents solved by the Newton
    iterations' own linear solver (`solve.stage_tangents_by`), equals the one of
    optimistix's default (lineax's LU: a LAPACK factorization in the compiled step)."""
    term = diffrax.ODETerm(lambda t, y, p: cylinder.scaled_rates(t, y, p))
    y0 = tuple(jnp.asarray(v) for v in (0.05, 0.5, 0.9, 0.8))  # scaled, mid-transient
    chord = diffrax.VeryChord(rtol=1e-10, atol=1e-10, linear_solver=CylinderSolve())
    solver = diffrax.Kvaerno3(root_finder=chord, scan_kind="lax")  # as under ForwardMode

    def step(theta):  # one step of 1 ms, stiff for the pressure; theta = (m, E)
        p = Params().replace(m=theta[0], E=theta[1])
        t0, t1 = jnp.asarray(0.0), jnp.asarray(1e-3)
        state = solver.init(term, t0, t1, y0, p)
        return jnp.stack(solver.step(term, t0, t1, y0, p, state, made_jump=False)[0])

    def jacobian(context):
        with context:  # only the trace matters
            lowered = jax.jit(jax.jacfwd(step)).lower(jnp.array([82.0, 1e8]))
        return lowered.as_text(), np.asarray(lowered.compile()(jnp.array([82.0, 1e8])))

    text, ours = jacobian(solve.stage_tangents_by(CylinderSolve()))
    default_text, reference = jacobian(contextlib.nullcontext())
    assert "getrf" in default_text and "getrf" not in text
    scale = np.abs(reference).max(axis=0)
    np.testing.assert_allclose(ours / scale, reference / scale, atol=1e-12)
    assert np.all(np.abs(reference).max(axis=0) > 0)


def test_solve_traces_with_the_stage_adjoint(monkeypatch):
    used = []

    def recording(linear_solver):
        used.append(type(linear_solver).__name__)
        return contextlib.nullcontext()

    monkeypatch.setattr(solve, "stage_tangents_by", recording)
    settings = lj.SolverSettings(solver="Kvaerno3", n_save=0, linear_solver="small")
    jax.eval_shape(lambda p: solve.solve(p, settings.structure(), settings.numbers()).status,
                   Params())
    assert used == ["SmallInverse"]
