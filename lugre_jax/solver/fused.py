"""Kvaerno's 3/2 ESDIRK as one fused diffrax solver: the sweeps' default step.

diffrax's `Kvaerno3` runs its stages in a loop over a generic Butcher tableau and each
implicit stage as an optimistix root find (a while loop of chord iterations). Under `vmap`
every one of those loops is batched, and tracing the nested loops through JAX's batching
rules is most of a cold compile. Here the same method (the same tableau, predictor,
linearization point, chord iteration and convergence test as diffrax's `Kvaerno3` with
`VeryChord`) is written out: three implicit stages, each exactly two chord iterations,
no inner loop at all. Measured (2026-12-12, chunks of 256, alternating): trace + compile
9.4-9.7 s against 15.4-17.0 s (fresh processes); a batch step with the sweep's metrics
0.6-0.85× the cost, but sporadic rejections raise the lockstep: the
sweep's solve of the bench's 1024 members ran 1.00-1.05× as fast.

The one difference from diffrax: where two chord iterations have not converged, diffrax
iterates on (up to 10 times) and this solver rejects the step instead (its error estimate
is set to infinity, so the step-size controller retries with a smaller step, as diffrax
does when its root find fails). With diffrax's κ = 0.01 that cost 4% more steps than
diffrax on the bench's 1024 members (609 against 583 on average); `solve.py` gives this
solver κ = 0.1 (Hairer & Wanner's range is 0.01-0.1): 551 steps, the same worst plateau
error (5.1e-6). `python -m benchmarks.fused_vs_diffrax` measures both side by side.

Derivatives: the Newton matrix is a constant of the step (`stop_gradient`), so a tangent
goes through the same two chord iterations as the state, converging to the stage's
implicit-function derivative at the same rate; reverse mode differentiates the unrolled
iterations.
"""

from __future__ import annotations

from typing import ClassVar

import diffrax
import diffrax._solver.kvaerno3 as _kvaerno3  # private: the tableau; diffrax is pinned
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from diffrax._local_interpolation import ThirdOrderHermitePolynomialInterpolation

# Kvaerno (2004) 3/2: diffrax's own tableau (so the method cannot drift from its Kvaerno3):
# the implicit stages' rows, their predictors (from the earlier stages' f), γ, the times
# and the solution and error weights.
_TABLEAU = _kvaerno3._kvaerno3_tableau
_A = tuple(tuple(float(a) for a in row) for row in _TABLEAU.a_lower)
_PREDICT = tuple(tuple(float(a) for a in row) for row in _TABLEAU.a_predictor)
_G = float(_TABLEAU.a_diagonal[1])
_C = tuple(float(c) for c in _TABLEAU.c)
_B_SOL = tuple(float(b) for b in _TABLEAU.b_sol)  # stiffly accurate: the last stage's state
_B_ERROR = tuple(float(b) for b in _TABLEAU.b_error)
_CHORD_ITERATIONS = 2
_RESOLUTION = 10 ** (2 - np.finfo(np.float64).precision)  # as VeryChord's `_small`


class FusedKvaerno3(diffrax.AbstractImplicitSolver, diffrax.AbstractAdaptiveSolver):
    """Kvaerno3 with its stages and chord iterations unrolled (see the module docstring).

    `root_finder` is a `diffrax.VeryChord` for its tolerances (set from the step-size
    controller by `with_stepsize_controller_tols`), `kappa`, `norm` and `linear_solver`
    (the Newton systems' solver, e.g. `linsolve.CylinderSolve`); it is not run as a loop.
    """

    term_structure: ClassVar = diffrax.AbstractTerm
    interpolation_cls: ClassVar = ThirdOrderHermitePolynomialInterpolation.from_k

    root_finder: optx.AbstractRootFinder
    root_find_max_steps: int = _CHORD_ITERATIONS  # fixed: the iterations are unrolled

    def order(self, terms):
        del terms
        return 3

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
            raise ValueError("FusedKvaerno3 expects a state of scalars")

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
        jac = jax.jacfwd(lambda y: f(t0 + _C[0] * h, y))(y0v + 2 * _G * h * f0)
        newton = jnp.eye(y0v.shape[0]) - _G * h * jax.lax.stop_gradient(jac)
        factored = solver.init(lx.MatrixLinearOperator(newton), {})

        fs = [f0]
        converged = jnp.array(True)
        for a, predict, c in zip(_A, _PREDICT, _C, strict=True):
            ti = t1 if c == 1 else t0 + c * h
            partial = y0v + h * sum(aj * fj for aj, fj in zip(a, fs, strict=False))
            fi = sum(pj * fj for pj, fj in zip(predict, fs, strict=False))
            sizes = []
            for _ in range(_CHORD_ITERATIONS):
                residual = fi - f(ti, partial + _G * h * fi)
                diff = solver.compute(factored, residual, {})[0]
                fi = fi - diff
                sizes.append(chord.norm(diff / (chord.atol + chord.rtol * jnp.abs(fi))))
            # VeryChord's test after its second iteration: the predicted remaining error
            # (increment · rate / (1 − rate)) below κ, in units of the tolerance.
            rate = sizes[-1] / sizes[-2]
            remaining = sizes[-1] * rate / (1 - rate)
            converged &= (sizes[-1] < _RESOLUTION) | ((remaining > 0) & (remaining < chord.kappa))
            fs.append(fi)

        y1v = y0v + h * sum(b * fj for b, fj in zip(_B_SOL, fs, strict=True))
        error = h * sum(b * fj for b, fj in zip(_B_ERROR, fs, strict=True))
        error = jnp.where(converged, error, jnp.inf)  # not converged: reject, smaller step
        ks = h * jnp.stack(fs)  # (stages, n)

        def tree(v):
            return jax.tree.unflatten(treedef, [v[..., i] for i in range(len(leaves))])

        y1 = tree(y1v)
        dense_info = dict(y0=y0, y1=y1, k=tree(ks))
        return y1, tree(error), dense_info, tree(fs[-1]), diffrax.RESULTS.successful
