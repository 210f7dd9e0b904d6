"""Jacobian reuse in the fused solvers (`settings.jacobian_reuse`, `fused.ReuseState`):
the chord iterations with a kept Jacobian still converge to the stages' solutions, so the
results stay within the tolerance of a new Jacobian every step, and the derivatives those
of the implicit function (the exact steady state's)."""

from __future__ import annotations

import dataclasses

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import spread_members

import lugre_jax as lj
from lugre_jax.model import cylinder
from lugre_jax.model.params import Params
from lugre_jax.model.steady import elasticities, steady_state
from lugre_jax.solver import fused
from lugre_jax.solver.batch import stack
from lugre_jax.solver.linsolve import CylinderSolve

Y0 = tuple(jnp.asarray(v) for v in (0.05, 0.5, 0.9, 0.8))  # scaled, mid-transient
TERM = diffrax.ODETerm(lambda t, y, p: cylinder.scaled_rates(t, y, p))
WIDTH = 32  # = fused.REFRESH_LANES: every lane that asks for a Jacobian gets one
SETTINGS = lj.SolverSettings(t1=1.5, solver="FusedKvaerno4", n_save=0, max_steps=2048)


def _solver(reuse: int, refresh_in_step: bool = True):
    chord = diffrax.VeryChord(rtol=1e-6, atol=1e-6, kappa=0.1, linear_solver=CylinderSolve())
    return fused.FusedKvaerno4(root_finder=chord, jacobian_reuse=reuse,
                               refresh_in_step=refresh_in_step)  # fmt: skip


def test_a_fresh_kept_jacobian_gives_the_step_without_reuse():
    """J built at the step's linearization point (as the step without reuse builds it):
    the same step, to rounding."""
    p, t0, t1 = Params(), jnp.asarray(0.1), jnp.asarray(0.1 + 1e-4)
    plain, reusing = _solver(0), _solver(10)
    ours = reusing.step(TERM, t0, t1, Y0, p, reusing.init(TERM, t0, t1, Y0, p), False)
    theirs = plain.step(TERM, t0, t1, Y0, p, plain.init(TERM, t0, t1, Y0, p), False)
    np.testing.assert_allclose(jnp.stack(ours[0]), jnp.stack(theirs[0]), rtol=1e-14)
    np.testing.assert_allclose(jnp.stack(ours[1]), jnp.stack(theirs[1]), rtol=1e-9, atol=1e-18)
    assert float(ours[3].age) == 1 and float(ours[3].urgent) == 0


def test_a_stale_jacobian_that_fails_asks_for_a_retry_with_a_fresh_one():
    """A kept J far from the state's (J = 0, two attempts old: the chord iteration becomes
    a functional iteration) does not converge on a stiff step: rejected (infinite error)
    and flagged `urgent`; the same step with a fresh J converges and is not flagged."""
    p, t0, t1 = Params(), jnp.asarray(0.1), jnp.asarray(0.1 + 1e-4)
    solver = _solver(10, refresh_in_step=False)
    fresh = solver.init(TERM, t0, t1, Y0, p)
    stale = fresh._replace(jac=tuple(jnp.zeros(()) for _ in fresh.jac), age=jnp.asarray(2.0))
    _, error, _, state, _ = solver.step(TERM, t0, t1, Y0, p, stale, False)
    assert np.all(np.isinf(jnp.stack(error))) and float(state.urgent) == 1
    _, error, _, state, _ = solver.step(TERM, t0, t1, Y0, p, fresh, False)
    assert np.all(np.isfinite(jnp.stack(error))) and float(state.urgent) == 0


def test_refresh_serves_failed_lanes_first_and_at_most_its_lanes():
    """A third of the lanes failed (one of them idle), a third is due: the failed running
    lanes are served, then due ones up to `REFRESH_LANES`, each with the J at its step's
    linearization point; the others keep theirs."""
    width = 3 * fused.REFRESH_LANES
    lanes = np.arange(width)
    solver = _solver(4, refresh_in_step=False)
    p = stack(spread_members(width, seed=3))
    t0, t1 = 0.1, 0.1 + 1e-4
    y0 = tuple(jnp.full(width, v) for v in Y0)
    state = jax.vmap(lambda p: solver.init(TERM, t0, t1, Y0, p))(p)
    urgent, due, running = lanes % 3 == 0, lanes % 3 == 1, lanes != 0
    state = state._replace(urgent=jnp.asarray(urgent, float), want=jnp.asarray(due, float),
                           age=jnp.full(width, 2.0),
                           jac=tuple(jnp.zeros(width) for _ in state.jac))  # fmt: skip
    out = fused.refresh_jacobians(solver, TERM, jnp.full(width, t0), jnp.full(width, t1), y0,
                                  p, state, jnp.asarray(running))  # fmt: skip
    served = np.asarray(out.age) == 0
    assert served.sum() == fused.REFRESH_LANES
    assert np.all(served[urgent & running]) and not served[0]
    assert np.all(np.asarray(out.urgent)[served] == 0)
    jac = np.stack([np.asarray(row) for row in out.jac])  # (16, W)
    assert np.all(np.any(jac[:, served] != 0, axis=0)) and np.all(jac[:, ~served] == 0)
    lane = 3
    f0 = jnp.stack([leaf[lane] for leaf in state.f0])
    t, point = solver.linearization_point(t0, t1, jnp.stack(Y0), f0)
    member = jax.tree.map(lambda a: a[lane], p)
    reference = jax.jacfwd(lambda y: jnp.stack(TERM.vf(t, tuple(y), member)))(point)
    np.testing.assert_allclose(jac[:, lane], np.asarray(reference).reshape(-1), rtol=1e-12)


def _session(settings, width=WIDTH, sensitivity=None):
    from lugre_jax.execution.session import Rows, Session, SessionSpec
    from lugre_jax.model.names import DEFAULTS
    from lugre_jax.sweep import queue

    spec = SessionSpec(settings=settings, base=(), sensitivity=sensitivity, width=width)
    session = Session(spec)

    def run(members):
        n = len(next(iter(members.values())))
        block = {"member": np.arange(n, dtype=np.int64), **members}
        parts = [session.solve(s.member, s.values)
                 for s in queue.segments([block], DEFAULTS, spec.segment, total=n)]
        rows = Rows.concatenate([*parts, session.finish()])
        order = np.argsort(rows.columns["member"])
        return {k: v[order] for k, v in rows.columns.items()}

    return run


@pytest.fixture(scope="module")
def members():
    return spread_members(48, seed=5)


@pytest.fixture(scope="module")
def plain(members):
    return _session(SETTINGS)(members)


def test_a_jacobian_kept_for_one_step_is_a_new_one_every_step(members, plain):
    """`jacobian_reuse = 1`: every lane's Jacobian is rebuilt by the loop before each step
    at the step's own linearization point, as the step without reuse builds it."""
    ours = _session(dataclasses.replace(SETTINGS, jacobian_reuse=1))(members)
    np.testing.assert_array_equal(ours["num_steps"], plain["num_steps"])
    for metric in ("v_plateau", "v_peak", "p2_peak", "t_gate0"):
        np.testing.assert_allclose(ours[metric], plain[metric], rtol=1e-12, err_msg=metric)


@pytest.fixture(scope="module")
def reused(members):
    settings = dataclasses.replace(SETTINGS, jacobian_reuse=10)
    return _session(settings, sensitivity=(("v_plateau",), ("m", "C", "E")))(members)


def test_reuse_keeps_the_metrics_within_the_tolerance(members, plain, reused):
    """Other steps, the same solution: within the solver's tolerance of the run with a new
    Jacobian every step, and the plateau on the exact steady state (as at the defaults:
    tests/test_simulator.py)."""
    assert np.all(reused["status"] == lj.Status.OK)
    for metric in ("v_plateau", "v_peak", "p2_peak", "t_gate0"):
        np.testing.assert_allclose(reused[metric], plain[metric], rtol=2e-5, err_msg=metric)
    exact = np.asarray(jax.vmap(lambda p: steady_state(p).v)(stack(members)))
    settled = reused["settled"] > 0
    np.testing.assert_allclose(reused["v_plateau"][settled], exact[settled], rtol=2e-5)


def test_reuse_keeps_the_derivatives_those_of_the_implicit_function(members, reused):
    """The tangents go through the same chord iterations as the state, with the kept
    (constant) Newton matrix: at the plateau they converge to the implicit-function
    derivative of the steady state (its elasticities: 0 for E)."""
    settled = np.flatnonzero(reused["settled"] > 0)[:8]
    for i in settled:
        p = Params(**{k: float(v[i]) for k, v in members.items()})
        exact = elasticities(p, ("m", "C"))
        v = reused["v_plateau"][i]
        for name in ("m", "C"):
            ours = reused[f"d_v_plateau_d_{name}"][i] * members[name][i] / v
            assert ours == pytest.approx(float(exact[name]), abs=1e-4), (i, name)
        assert abs(reused["d_v_plateau_d_E"][i] * members["E"][i] / v) < 1e-4
