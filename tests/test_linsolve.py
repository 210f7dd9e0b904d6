"""The linear solvers of the Newton iterations against dense references."""

import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import pytest
from conftest import spread_members

from lugre_jax.model import cylinder, friction
from lugre_jax.model.params import Params
from lugre_jax.solver.batch import run_batch
from lugre_jax.solver.linsolve import _ZEROS, CylinderSolve, SmallInverse
from lugre_jax.solver.settings import SolverSettings


def _jacobian(p, y, model):
    y = tuple(jnp.asarray(v, dtype=float) for v in y)
    rows = jax.jacfwd(lambda yy: cylinder.scaled_rates(0.0, yy, p, model))(y)
    return np.array([[float(rows[i][j]) for j in range(4)] for i in range(4)])


@pytest.mark.parametrize("name", sorted(friction.MODELS))
def test_cylinder_jacobian_has_the_assumed_zeros(name):
    """CylinderSolve relies on these zeros; a model change that breaks them fails here."""
    rng = np.random.default_rng(3)
    for members in (spread_members(4, seed=5),):
        for i in range(4):
            p = Params(**{k: float(v[i]) for k, v in members.items()})
            for y in [(0.0,) * 4, tuple(rng.normal(size=4)), (0.5, -0.2, 2.0, 1.1)]:
                jac = _jacobian(p, y, friction.MODELS[name])
                assert np.all(np.isfinite(jac))
                for ij in _ZEROS:
                    assert jac[ij] == 0.0, (name, ij, y)


def _solve(solver, matrix, b, transpose=False):
    operator = lx.MatrixLinearOperator(jnp.asarray(matrix))
    state = solver.init(operator, {})
    if transpose:
        state, _ = solver.transpose(state, {})
    solution, result, _ = solver.compute(state, jnp.asarray(b), {})
    return np.asarray(solution), result


@pytest.mark.parametrize("transpose", [False, True])
def test_cylinder_solve_matches_dense_solve(transpose):
    rng = np.random.default_rng(0)
    for scale in (1e-3, 1.0, 1e3):  # from nearly I (small steps) to stiff
        for _ in range(20):
            matrix = np.eye(4) - scale * rng.normal(size=(4, 4))
            for ij in _ZEROS:
                matrix[ij] = 0.0
            b = rng.normal(size=4)
            expected = np.linalg.solve(matrix.T if transpose else matrix, b)
            for solver in (CylinderSolve(), SmallInverse()):
                solution, result = _solve(solver, matrix, b, transpose)
                assert result == lx.RESULTS.successful
                np.testing.assert_allclose(solution, expected, rtol=1e-8, atol=1e-10)


def test_cylinder_solve_reports_singular():
    matrix = np.eye(4)
    matrix[1, 1] = 0.0  # v decoupled with a zero pivot: the Schur complement is 0
    _, result = _solve(CylinderSolve(), matrix, np.ones(4))
    assert result == lx.RESULTS.singular


def test_linear_solvers_give_the_same_solution():
    """The chord method's fixed point does not depend on how its systems are solved."""
    params = jax.tree.map(jnp.asarray, Params())
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), params)
    batch = batch.replace(E=jnp.array([1e9, 3e7]), sigma0=jnp.array([1e7, 1e5]))
    out = {}
    for name in ("cylinder", "small", "lu"):
        settings = SolverSettings(t1=1.0, solver="Kvaerno3", n_save=0, linear_solver=name)
        out[name] = {k: np.asarray(v) for k, v in run_batch(batch, settings).items()}
    for name in ("small", "lu"):
        for key in ("v_plateau", "v_peak", "p2_peak", "x_end"):
            np.testing.assert_allclose(out[name][key], out["cylinder"][key], rtol=1e-7)
