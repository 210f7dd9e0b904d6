"""Where a step of the batched solve spends its time.

    .venv/bin/python -m benchmarks.profile_step [--members 256] [--repeats 5]

On `--members` identical default members (so no lockstep waste), the sweep defaults
(Kvaerno3, rtol = atol = 1e-6, n_save = 0):

- the whole solve, as ns per member-step (batch time ÷ steps ÷ members);
- its parts, each timed batched over the same members inside one compiled loop of 1000
  repeats (so dispatch is amortised): the vector field, its 4×4 Jacobian (`jax.jacfwd`,
  what diffrax's chord method builds once per step), the unrolled 4×4 inverse, and the
  matrix-vector product of a Newton iteration;
- the number of vector-field evaluations per step of one member (counted by a host
  callback in an unbatched run; the Jacobian's evaluations are included).

The remainder (step − evaluations × their cost) is diffrax's bookkeeping: error estimate,
step-size control, saving the step, the event check, the while loop. Medians of repeats.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _median(fn, repeats):
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--members", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--linear-solver", default="cylinder", choices=["cylinder", "small", "lu"])
    args = parser.parse_args(argv)

    from lugre_jax import runtime

    runtime.configure()
    import jax
    import jax.numpy as jnp
    import lineax as lx

    from lugre_jax.model import cylinder
    from lugre_jax.model.params import Params
    from lugre_jax.solver.batch import stack
    from lugre_jax.solver.linsolve import CylinderSolve, small_inverse
    from lugre_jax.solver.solve import SolverSettings, solve

    n = args.members
    settings = SolverSettings(t1=1.5, solver="Kvaerno3", n_save=0, max_steps=4096,
                              linear_solver=args.linear_solver)
    params = stack({"m": np.full(n, 82.0)})
    solve_batch = jax.jit(jax.vmap(lambda p: solve(p, settings).num_steps))
    steps = int(np.max(solve_batch(params)))
    t_solve = _median(lambda: jax.block_until_ready(solve_batch(params)), args.repeats)
    ns_step = 1e9 * t_solve / steps / n

    # A mid-transient state (scaled), the same for every member.
    y = tuple(jnp.full(n, value) for value in (0.05, 0.5, 0.9, 0.8))
    reps = 1000

    def looped(body):
        def run(p, y):
            def step(_, carry):
                out = body(p, carry)
                # Feed a vanishing multiple back so the loop cannot be hoisted.
                tiny = 1e-300 * sum(jnp.sum(o) for o in jax.tree.leaves(out))
                return tuple(c + tiny for c in carry)

            return jax.lax.fori_loop(0, reps, step, y)

        fn = jax.jit(jax.vmap(run))
        return 1e9 * _median(lambda: jax.block_until_ready(fn(params, y)), args.repeats) / reps / n

    def field(p, y):
        return cylinder.scaled_rates(0.0, y, p)

    def jac(p, y):
        return jnp.stack([jnp.stack(row) for row in jax.jacfwd(lambda yy: field(p, yy))(y)])

    def inverse(p, y):
        return small_inverse(jac(p, y))

    def structured(p, y):
        operator = lx.MatrixLinearOperator(jnp.eye(4) - 1e-3 * jac(p, y))
        return CylinderSolve().init(operator, {})[0].factors

    matrix = jnp.eye(4) + 0.1

    def matvec(p, y):
        return tuple(matrix @ jnp.stack(y))

    parts = {"vector field": looped(field), "jacobian (jacfwd)": looped(jac),
             "jacobian + 4x4 inverse": looped(inverse),
             "jacobian + structured factors": looped(structured),
             "4x4 matvec": looped(matvec)}  # fmt: skip

    # Vector-field evaluations per step, one member, unbatched: a host callback counts them.
    calls = [0]

    def counted(p):
        def rates(t, y, p):
            jax.debug.callback(lambda: calls.__setitem__(0, calls[0] + 1))
            return cylinder.scaled_rates(t, y, p)

        import diffrax

        from lugre_jax.solver.solve import _make_solver

        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(rates), _make_solver(settings), 0.0, settings.t1, None,
            (jnp.zeros(()),) * 4, p, stepsize_controller=diffrax.PIDController(
                rtol=settings.rtol, atol=settings.atol, dtmax=settings.dt_max,
                pcoeff=settings.pcoeff, icoeff=settings.icoeff),
            max_steps=settings.max_steps, throw=False)  # fmt: skip
        return sol.stats["num_steps"], sol.stats["num_accepted_steps"]

    one_steps, accepted = (int(s) for s in jax.jit(counted)(Params()))
    evals = calls[0] / one_steps
    f_cost = parts["vector field"]
    row = {"members": n, "steps": steps, "ns_per_member_step": ns_step,
           "parts_ns_per_member": parts, "field_evals_per_step": evals,
           "accepted_fraction": accepted / one_steps,
           "field_share_of_step": evals * f_cost / ns_step,
           "linear_solver": args.linear_solver}  # fmt: skip
    print(json.dumps(row, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
