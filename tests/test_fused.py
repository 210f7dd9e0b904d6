"""The fused Kvaerno solvers (FusedKvaerno4: the sweeps' default step) against diffrax's
Kvaerno3/4 and against finite differences."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax.model import cylinder, friction
from lugre_jax.model.params import Params
from lugre_jax.model.steady import elasticities
from lugre_jax.solver import solve
from lugre_jax.solver.batch import run_batch, stack
from lugre_jax.solver.fused import FusedKvaerno3, FusedKvaerno4
from lugre_jax.solver.linsolve import CylinderSolve
from lugre_jax.solver.sensitivity import run_batch_with_jacobian

Y0 = tuple(jnp.asarray(v) for v in (0.05, 0.5, 0.9, 0.8))  # scaled, mid-transient


def _step(solver, h):
    term = diffrax.ODETerm(lambda t, y, p: cylinder.scaled_rates(t, y, p))
    p, t0, t1 = Params(), jnp.asarray(0.1), jnp.asarray(0.1 + h)
    state = solver.init(term, t0, t1, Y0, p)
    y1, error, _, _, _ = solver.step(term, t0, t1, Y0, p, state, jnp.asarray(False))
    return np.asarray(jnp.stack(y1)), np.asarray(jnp.stack(error))


@pytest.mark.parametrize("fused, diffrax_solver", [(FusedKvaerno3, diffrax.Kvaerno3),
                                                    (FusedKvaerno4, diffrax.Kvaerno4)])
@pytest.mark.parametrize("h", [1e-5, 1e-4, 1e-3])
def test_step_equals_diffrax_kvaerno(fused, diffrax_solver, h):
    """Same tableau, predictor, linearization point and chord iterations: where diffrax
    converges in two iterations the step is the same to rounding; where it diverges (the
    1 ms step from this state) both reject (an infinite error estimate)."""
    chord = diffrax.VeryChord(rtol=1e-6, atol=1e-6, linear_solver=CylinderSolve())
    ours = _step(fused(root_finder=chord), h)
    theirs = _step(diffrax_solver(root_finder=chord), h)
    if h < 1e-3:
        np.testing.assert_allclose(ours[0], theirs[0], rtol=1e-13)
        np.testing.assert_allclose(ours[1], theirs[1], rtol=1e-9, atol=1e-18)
        assert np.all(np.isfinite(ours[1]))
    else:
        assert np.all(np.isinf(ours[1])) and np.all(np.isinf(theirs[1]))


@pytest.mark.parametrize("names", [("FusedKvaerno3", "Kvaerno3"), ("FusedKvaerno4", "Kvaerno4")])
def test_sweep_solve_matches_diffrax_kvaerno(spread_batch, names):
    """At the sweep tolerances, on members spread over every parameter: the metrics agree
    with diffrax's Kvaerno3/4 to the tolerance (the two take slightly different steps)."""
    members, params, _ = spread_batch
    ours, theirs = (
        run_batch(params, lj.SolverSettings(t1=2.0, solver=name, n_save=0)) for name in names
    )
    assert np.all(np.asarray(ours["status"]) == lj.Status.OK)
    for metric in ("v_plateau", "v_peak", "p2_peak", "t_gate0"):
        np.testing.assert_allclose(ours[metric], theirs[metric], rtol=2e-5, err_msg=metric)


SETTINGS = lj.SolverSettings(t1=2.5, solver="FusedKvaerno4", rtol=1e-8, atol=1e-8, n_save=0,
                             gates=((0.04, 0.08),))  # fmt: skip
MEMBERS = {"m": np.array([82.0, 110.0]), "C": np.array([0.337e-6, 0.3e-6]),
           "E": np.array([1e8, 4e8]), "sigma0": np.array([5e6, 3e5])}  # fmt: skip
WRT = ("m", "C", "E", "sigma0")


@pytest.fixture(scope="module")
def jacobian():
    params = stack(MEMBERS)
    out = run_batch_with_jacobian(params, SETTINGS, ("v_plateau", "v_peak", "t_gate0"), WRT)
    return params, {k: np.asarray(v) for k, v in out.items()}


def test_plateau_elasticities_match_implicit_function_theorem(jacobian):
    params, out = jacobian
    exact = jax.vmap(lambda p: elasticities(p, WRT))(params)
    for name in WRT:
        np.testing.assert_allclose(out[f"e_v_plateau_{name}"], np.asarray(exact[name]),
                                   atol=1e-4, err_msg=name)  # fmt: skip


@pytest.mark.parametrize("name", WRT)
def test_transient_derivatives_match_central_differences(jacobian, name):
    params, out = jacobian
    base = np.asarray(getattr(params, name))
    h = 1e-4 * base
    up, down = (run_batch(params.replace(**{name: jnp.asarray(base + s * h)}), SETTINGS)
                for s in (1, -1))  # fmt: skip
    for metric in ("v_peak", "t_gate0"):
        fd = (np.asarray(up[metric]) - np.asarray(down[metric])) / (2 * h)
        scale = base / np.asarray(out[metric])  # elasticity units, as test_gradients.py
        np.testing.assert_allclose(out[f"d_{metric}_d_{name}"] * scale, fd * scale, atol=3e-3,
                                   err_msg=metric)  # fmt: skip


def test_is_the_sweep_default():
    from lugre_jax.sweep.config import parse_config

    config = parse_config({"sweep": {"method": "grid"}, "params": {"m": {"values": [82.0]}}})
    assert config.simulation.solver == "FusedKvaerno4"
    solver = solve.make_solver(config.simulation.structure(), config.simulation.numbers())
    assert isinstance(solver, FusedKvaerno4)


# A member of the bench's four-parameter design (Sobol, seed 0, member 160 of 1,024) on
# whose plateau VeryChord's rate test alone rejected 51 converged steps of FusedKvaerno4
# (and 9 of FusedKvaerno3): the increments were at rounding level, their rate noise.
PLATEAU_MEMBER = {"m": 106.1038015037775, "C": 4.442543787881732e-07,
                  "E": 914934573.1819216, "sigma0": 3262623.6793138357}  # fmt: skip


@pytest.mark.parametrize("name", ["FusedKvaerno3", "FusedKvaerno4"])
def test_plateau_steps_are_not_rejected_for_rounding(name):
    """`fused.NEGLIGIBLE`: once the transient has died out (t > 0.3 s of 1.5 s), no step
    of this member is rejected for an unconverged chord iteration, and every step there is
    accepted or shrunk by the error estimate only."""
    settings = lj.SolverSettings(t1=1.5, solver=name, n_save=0, max_steps=2048)
    structure, numbers = settings.structure(), settings.numbers()
    p = Params(**{k: jnp.asarray(v) for k, v in PLATEAU_MEMBER.items()})
    term = solve.term(friction.get("lugre"))
    solver, controller = solve.make_solver(structure, numbers), solve.make_controller(numbers)

    @jax.jit
    def attempt(t0, t1, y, state, inv):
        y1, error, _, state1, _ = solver.step(term, t0, t1, y, p, state, False)
        keep, t_prev, t_next, _, (i0, i1, _), _ = controller.adapt_step_size(
            t0, t1, y, y1, p, error, solver.error_order(term), (*inv, False))
        return keep, t_prev, t_next, y1, state1, (i0, i1), jnp.all(jnp.isfinite(jnp.stack(error)))

    y, t0, t1 = (jnp.zeros(()),) * 4, 0.0, 0.01
    state, inv = solver.init(term, 0.0, t1, y, p), (jnp.ones(()), jnp.ones(()))
    late_rejections, attempts = 0, 0
    while t0 < 1.5 and attempts < 2048:
        keep, t_prev, t_next, y1, state1, inv, finite = attempt(t0, min(t1, 1.5), y, state, inv)
        late_rejections += int(t0 > 0.3 and not bool(finite))
        if keep:
            y, state = y1, state1
        t0, t1, attempts = float(t_prev), float(t_next), attempts + 1
    assert t0 >= 1.5
    assert late_rejections == 0
