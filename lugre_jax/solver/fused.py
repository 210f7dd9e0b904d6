"""diffrax's Kvaerno ESDIRK methods as fused diffrax solvers: the sweeps' default step.

diffrax's `Kvaerno3/4/5` run their stages in a loop over a generic Butcher tableau and
each implicit stage as an optimistix root find (a while loop of chord iterations). Under
`vmap` every one of those loops is batched, and tracing the nested loops through JAX's
batching rules is most of a cold compile. Here the same methods (diffrax's own tableaus,
predictors, linearization point, chord iteration and convergence test, as `Kvaerno*` with
`VeryChord`) are written out: each implicit stage exactly two chord iterations, no inner
loop at all: a shorter cold trace and compile (`python -m benchmarks.fused_vs_diffrax`
measures both).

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

Jacobian reuse (`jacobian_reuse` > 0, an option; off by default): each lane keeps its
Jacobian across steps (`ReuseState`), as CVODES does, and the slot loop rebuilds it for a
few lanes at a time (`refresh_jacobians`: under `vmap` a per-lane select would still
evaluate it in every lane) when it is old, when the chord iteration contracted slowly, or,
first, when a step with it did not converge (that step is retried at the same h). Only the
iteration changes, not the method: the residual is exact, so the stages converge to the
same solutions and the tangents to the same derivatives. On the bench's members it is
slower (docs/performance.md, "Jacobian reuse"): the Jacobian is a small part of a step
here, and two chord iterations with a Jacobian of an earlier step often miss the
convergence test, each miss a whole attempt more (a third iteration, measured, costs more
than the Jacobian it spares).
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import diffrax
import equinox as eqx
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
# Jacobian reuse (`jacobian_reuse` > 0, see `ReuseState`): a kept Jacobian is rebuilt
# before the next step once the slowest chord contraction of a step (the ratio of its two
# increments, over the stages) is above this bound; chosen on the work-precision
# measurement of docs/performance.md ("Jacobian reuse").
SLOW_RATE = 0.2
# The most lanes whose Jacobians the slot loop rebuilds in one iteration (the others keep
# theirs one iteration longer): a narrow batch, as the loop finalizes its slots.
REFRESH_LANES = 32


class ReuseState(NamedTuple):
    """A fused solver's state with Jacobian reuse (every leaf a scalar: rows of the slot
    loop's state): f at the start of the step, the kept Jacobian J of the vector field
    (row-major; the Newton matrix I − γhJ is formed and factored from it every step, at
    that step's γh, so a change of h never makes it stale), the attempts since J was
    built, and whether J should be rebuilt: `want` (it is old, or the last chord iteration
    contracted slowly) or `urgent` (a step with the kept J did not converge: rejected, it is
    retried at the same h with a fresh J)."""

    f0: tuple
    jac: tuple
    age: jax.Array
    want: jax.Array
    urgent: jax.Array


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
    # 0: the Jacobian is computed at every step (diffrax's VeryChord); N > 0: kept across
    # steps in `ReuseState` for at most N attempts (see `SLOW_RATE`).
    jacobian_reuse: int = eqx.field(static=True, default=0)
    # With reuse, whether the step rebuilds a Jacobian that is due itself (a select per
    # lane: correct, but the Jacobian is then evaluated at every step) or its caller does,
    # for a few lanes at a time (`refresh_jacobians`: the slot loop).
    refresh_in_step: bool = eqx.field(static=True, default=True)

    tableau: ClassVar[_Tableau]
    method_order: ClassVar[int]

    def order(self, terms):
        del terms
        return self.method_order

    def init(self, terms, t0, t1, y0, args):
        f0 = terms.vf(t0, y0, args)  # first same as last: f at the start of a step
        if not self.jacobian_reuse:
            return f0
        jac = self.fresh_jacobian(terms, t0, t1, y0, args, jnp.stack(jax.tree.leaves(f0)))
        zero = jnp.zeros(())
        return ReuseState(f0, tuple(jac.reshape(-1)), zero, zero, zero)

    def linearization_point(self, t0, t1, y0v, f0):
        """Where the step from t0 to t1 linearizes: the first implicit stage's predictor,
        as diffrax does."""
        tab, h = self.tableau, t1 - t0
        return t0 + tab.c[0] * h, y0v + (tab.a[0][0] + tab.gamma * tab.predict[0][0]) * h * f0

    def fresh_jacobian(self, terms, t0, t1, y0, args, f0v):
        """J at the linearization point of the step from t0 to t1 (no tangent)."""
        f, y0v, _ = _flat(terms, y0, args)
        point_t, point = self.linearization_point(t0, t1, y0v, f0v)
        return jax.lax.stop_gradient(jax.jacfwd(lambda y: f(point_t, y))(point))

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        chord = self.root_finder
        solver = chord.linear_solver
        f, y0v, treedef = _flat(terms, y0, args)
        leaves = jax.tree.leaves(y0)
        reuse = self.jacobian_reuse > 0
        kept = solver_state.f0 if reuse else solver_state
        # First same as last, except after a jump of the solution (jump_ts; none in our
        # solves). A select, not `lax.cond`: a conditional in the loop body made XLA copy
        # the saved-steps buffers each step (2× the cost of a step, measured).
        f0 = jnp.where(made_jump, f(t0, y0v), jnp.stack(jax.tree.leaves(kept)))
        h = t1 - t0
        tab = self.tableau
        g = tab.gamma
        if not reuse:
            # Linearized once per step at the first implicit stage's predictor, as diffrax.
            start = y0v + (tab.a[0][0] + g * tab.predict[0][0]) * h * f0
            jac = jax.jacfwd(lambda y: f(t0 + tab.c[0] * h, y))(start)
        else:
            n = y0v.shape[0]
            jac = jnp.stack(solver_state.jac).reshape(n, n)
            age = solver_state.age
            if self.refresh_in_step:
                due = (solver_state.want > 0) | (solver_state.urgent > 0)
                due |= age >= self.jacobian_reuse
                jac = jnp.where(due, self.fresh_jacobian(terms, t0, t1, y0, args, f0), jac)
                age = jnp.where(due, 0.0, age)
        newton = jnp.eye(y0v.shape[0]) - g * h * jax.lax.stop_gradient(jac)
        factored = solver.init(lx.MatrixLinearOperator(newton), {})

        fs = [f0]
        converged = jnp.array(True)
        slowest = jnp.zeros(())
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
            if reuse:  # an increment at rounding level says nothing of the contraction
                slowest = jnp.maximum(slowest, jnp.where(sizes[-1] < NEGLIGIBLE, 0.0, rate))
            fs.append(fi)

        y1v = y0v + h * sum(b * fj for b, fj in zip(tab.b_sol, fs, strict=True))
        error = h * sum(b * fj for b, fj in zip(tab.b_error, fs, strict=True))
        error = jnp.where(converged, error, jnp.inf)  # not converged: reject, smaller step
        ks = h * jnp.stack(fs)  # (stages, n)

        def tree(v):
            return jax.tree.unflatten(treedef, [v[..., i] for i in range(len(leaves))])

        y1 = tree(y1v)
        dense_info = dict(y0=y0, y1=y1, k=tree(ks))
        state = tree(fs[-1])
        if reuse:
            age = age + 1
            want = (age >= self.jacobian_reuse) | ~(slowest <= SLOW_RATE)
            urgent = ~converged & (age > 1)  # not converged with a J of an earlier step
            state = ReuseState(state, tuple(jac.reshape(-1)), age, want.astype(age.dtype),
                               urgent.astype(age.dtype))  # fmt: skip
        return y1, tree(error), dense_info, state, diffrax.RESULTS.successful


def _flat(terms, y0, args):
    """The vector field on the flat (n,) state, y0 flat, and y0's tree."""
    leaves, treedef = jax.tree.flatten(y0)
    if any(jnp.ndim(leaf) != 0 for leaf in leaves):
        raise ValueError("the fused Kvaerno solvers expect a state of scalars")

    def f(t, y):
        out = terms.vf(t, jax.tree.unflatten(treedef, list(y)), args)
        return jnp.stack(jax.tree.leaves(out))

    return f, jnp.stack(leaves), treedef


def refresh_jacobians(solver: _FusedKvaerno, terms, t0, t1, y0, args, state: ReuseState,
                      running) -> ReuseState:
    """Rebuild the Jacobians that are due in a batch of lanes (every leaf of shape (W,)),
    at most `REFRESH_LANES` of them, those whose last step did not converge first: each
    at the linearization point of the lane's next step, from t0 to t1. `solver` has
    `refresh_in_step=False`; a lane not served keeps its Jacobian (and its flags) for
    another iteration."""
    width = t0.shape[0]
    lanes = min(REFRESH_LANES, width)
    due = (state.want > 0) | (state.age >= solver.jacobian_reuse)
    score = jnp.where(running, 2.0 * state.urgent + due, 0.0)
    top, index = jax.lax.top_k(score, lanes)
    served = top > 0
    take = lambda tree: jax.tree.map(lambda leaf: jax.lax.stop_gradient(leaf[index]), tree)  # noqa: E731
    f0 = jnp.stack(take(state.f0))  # (n, lanes)
    jac = jax.vmap(solver.fresh_jacobian, in_axes=(None, 0, 0, 0, 0, 1))(
        terms, take(t0), take(t1), take(y0), take(args), f0)  # (lanes, n, n)
    rows = jnp.stack(state.jac)  # (n², W)
    rows = rows.at[:, index].set(jnp.where(served, jac.reshape(lanes, -1).T, rows[:, index]))
    clear = lambda leaf, value: leaf.at[index].set(jnp.where(served, value, leaf[index]))  # noqa: E731
    return ReuseState(state.f0, tuple(rows), clear(state.age, 0.0), clear(state.want, 0.0),
                      clear(state.urgent, 0.0))  # fmt: skip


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
