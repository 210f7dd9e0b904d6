"""diffrax's Kvaerno ESDIRK methods as fused diffrax solvers: the sweeps' default step.

diffrax's `Kvaerno3/4/5` run their stages in a loop over a generic Butcher tableau and
each implicit stage as an optimistix root find (a while loop of chord iterations). Under
`vmap` every one of those loops is batched, and tracing the nested loops through JAX's
batching rules is most of a cold compile. Here the same methods (diffrax's own tableaus,
predictors, linearization point, chord iteration and convergence test, as `Kvaerno*` with
`VeryChord`) are written out: each implicit stage exactly two chord iterations, no inner
loop at all. Measured (2026-12-12, chunks of 256, alternating): trace + compile 9.4-9.7 s
against 15.4-17.0 s for `Kvaerno3` (fresh processes).

Two differences from diffrax's convergence test:
- where two chord iterations have not converged, diffrax iterates on (up to 10 times) and
  this solver rejects the step instead (its error estimate is set to infinity, so the
  step-size controller retries with a smaller step, as diffrax does when its root find
  fails). With diffrax's κ = 0.01 that cost FusedKvaerno3 4% more steps than diffrax on the
  bench's 1024 members (609 against 583 on average); `settings.DEFAULT_KAPPA` gives these
  solvers κ = 0.1 (Hairer & Wanner's range is 0.01-0.1).
- an increment below `NEGLIGIBLE` (in units of the tolerance) is converged, whatever the
  rate of the last two increments. VeryChord's test, remaining error ≈ increment · rate /
  (1 − rate) < κ, already holds there for every rate below 0.99; the rule differs only where
  the measured rate is ≥ 0.99, and at increments a thousand times below the tolerance that
  rate is rounding noise. On the plateau (f ≈ 0, steps at `dt_max`) the rate test rejected
  such converged steps at random, FusedKvaerno4's most of all (`tests/test_fused.py`
  follows a member of the bench over its plateau).

`FusedKvaerno4` (4/3, four implicit stages) is the sweeps' default: at rtol = atol = 1e-6
it takes fewer steps than FusedKvaerno3 on the bench's members, each dearer, and solves
more members per second at the same worst plateau error (`benchmarks/engine_variants.py`
compares them).

Derivatives: the Newton matrix is a constant of the step (`stop_gradient`), so a tangent
goes through the same two chord iterations as the state, converging to the stage's
implicit-function derivative at the same rate; reverse mode differentiates the unrolled
iterations.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import jax
import jax.numpy as jnp
import lineax as lx
import optimistix as optx


class _Tableau:
    """A Kvaerno tableau of diffrax's as Python floats (so the method cannot drift from
    diffrax's): the implicit stages' rows, their predictors (from the earlier stages' f),
    γ, the times and the solution and error weights."""

    def __init__(self, tableau):
        self.a = tuple(tuple(float(a) for a in row) for row in tableau.a_lower)
        self.predict = tuple(tuple(float(a) for a in row) for row in tableau.a_predictor)
        self.gamma = float(tableau.a_diagonal[1])
        self.c = tuple(float(c) for c in tableau.c)
        self.b_sol = tuple(float(b) for b in tableau.b_sol)  # stiffly accurate: the last stage
        self.b_error = tuple(float(b) for b in tableau.b_error)


_CHORD_ITERATIONS = 2
NEGLIGIBLE = 1e-3  # a chord increment this far below the tolerance: converged (see above)


class _FusedKvaerno(diffrax.AbstractImplicitSolver, diffrax.AbstractAdaptiveSolver):
    """A Kvaerno method with its stages and chord iterations unrolled (see the module
    docstring); `tableau` and `method_order` are set by each method's class.

    `root_finder` is a `diffrax.VeryChord` for its tolerances (set from the step-size
    controller by `with_stepsize_controller_tols`), `kappa`, `norm` and `linear_solver`
    (the Newton systems' solver, e.g. `linsolve.CylinderSolve`); it is not run as a loop.
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    root_finder: optx.AbstractRootFinder
    root_find_max_steps: int = _CHORD_ITERATIONS  # fixed: the iterations are unrolled

    tableau: ClassVar[_Tableau]
    method_order: ClassVar[int]

    def order(self, terms):
        del terms
        return self.method_order

    def init(self, terms, t0, t1, y0, args):
        del t1
        return terms.vf(t0, y0, args)  # first same as last: f at the start of a step

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        chord = self.root_finder
        solver = chord.linear_solver
        leaves, treedef = jax.tree.flatten(y0)
        if any(jnp.ndim(leaf) != 0 for leaf in leaves):
            raise ValueError(f"{type(self).__name__} expects a state of scalars")

        def f(t, y):  # the vector field on the flat (n,) state
            out = terms.vf(t, jax.tree.unflatten(treedef, list(y)), args)
            return jnp.stack(jax.tree.leaves(out))

        y0v = jnp.stack(leaves)
        # First same as last, except after a jump of the solution (jump_ts; none in our
        # solves). A select, not `lax.cond`: a conditional in the loop body made XLA copy
        # the saved-steps buffers each step (2× the cost of a step, measured).
        f0 = jnp.where(made_jump, f(t0, y0v), jnp.stack(jax.tree.leaves(solver_state)))
        h = t1 - t0
        # Linearized once per step at the first implicit stage's predictor, as diffrax.
        tab = self.tableau
        g = tab.gamma
        start = y0v + (tab.a[0][0] + g * tab.predict[0][0]) * h * f0
        jac = jax.jacfwd(lambda y: f(t0 + tab.c[0] * h, y))(start)
        newton = jnp.eye(y0v.shape[0]) - g * h * jax.lax.stop_gradient(jac)
        factored = solver.init(lx.MatrixLinearOperator(newton), {})

        fs = [f0]
        converged = jnp.array(True)
        for a, predict, c in zip(tab.a, tab.predict, tab.c, strict=True):
            ti = t1 if c == 1 else t0 + c * h
            partial = y0v + h * sum(aj * fj for aj, fj in zip(a, fs, strict=False))
            fi = sum(pj * fj for pj, fj in zip(predict, fs, strict=False))
            sizes = []
            for _ in range(_CHORD_ITERATIONS):
                residual = fi - f(ti, partial + g * h * fi)
                diff = solver.compute(factored, residual, {})[0]
                fi = fi - diff
                sizes.append(chord.norm(diff / (chord.atol + chord.rtol * jnp.abs(fi))))
            # VeryChord's test after its second iteration: the predicted remaining error
            # (increment · rate / (1 − rate)) below κ, in units of the tolerance; or an
            # increment too small for its rate to mean anything (the module docstring).
            rate = sizes[-1] / sizes[-2]
            remaining = sizes[-1] * rate / (1 - rate)
            converged &= (sizes[-1] < NEGLIGIBLE) | ((remaining > 0) & (remaining < chord.kappa))
            fs.append(fi)

        y1v = y0v + h * sum(b * fj for b, fj in zip(tab.b_sol, fs, strict=True))
        error = h * sum(b * fj for b, fj in zip(tab.b_error, fs, strict=True))
        error = jnp.where(converged, error, jnp.inf)  # not converged: reject, smaller step
        ks = h * jnp.stack(fs)  # (stages, n)

        def tree(v):
            return jax.tree.unflatten(treedef, [v[..., i] for i in range(len(leaves))])

        y1 = tree(y1v)
        dense_info = dict(y0=y0, y1=y1, k=tree(ks))
        return y1, tree(error), dense_info, tree(fs[-1]), diffrax.RESULTS.successful


class FusedKvaerno3(_FusedKvaerno):
    """Kvaerno's 3/2 method (diffrax's `Kvaerno3`), fused: 3 implicit stages."""

    tableau: ClassVar[_Tableau] = _Tableau(diffrax.Kvaerno3.tableau)
    method_order: ClassVar[int] = 3


class FusedKvaerno4(_FusedKvaerno):
    """Kvaerno's 4/3 method (diffrax's `Kvaerno4`), fused: 4 implicit stages."""

    tableau: ClassVar[_Tableau] = _Tableau(diffrax.Kvaerno4.tableau)
    method_order: ClassVar[int] = 4


class FusedKvaerno5(_FusedKvaerno):
    """Kvaerno's 5/4 method (diffrax's `Kvaerno5`), fused: 6 implicit stages."""

    tableau: ClassVar[_Tableau] = _Tableau(diffrax.Kvaerno5.tableau)
    method_order: ClassVar[int] = 5
