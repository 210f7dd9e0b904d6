"""Cost per member-step of the vmapped solve: state layout and Newton linear solver.

    .venv/bin/python -m benchmarks.step_cost [--members 256] [--repeats 5]

Four variants on the same identical members (so no lockstep waste): the state as a (4,)
array or as a tuple of scalars (what `cylinder.rates` uses), and lineax's LU or the unrolled
4×4 inverse of `lugre_jax/linsolve.py`. Medians of repeats; quote the ratios.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--members", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--solver", default="Kvaerno3")
    args = parser.parse_args(argv)

    from lugre_jax import runtime

    runtime.configure()
    import diffrax
    import jax
    import jax.numpy as jnp
    import lineax as lx

    from lugre_jax.model import cylinder
    from lugre_jax.solver.batch import stack
    from lugre_jax.solver.linsolve import SmallInverse
    from lugre_jax.solver.solve import SOLVERS

    params = stack({"m": np.full(args.members, 82.0)})

    def array_rates(t, y, p):
        return jnp.stack(cylinder.scaled_rates(t, tuple(y[i] for i in range(4)), p))

    def make(layout: str, linear: str):
        def one(p):
            root = diffrax.with_stepsize_controller_tols(diffrax.VeryChord)(
                linear_solver=SmallInverse() if linear == "small" else lx.LU()
            )
            zero = jnp.zeros(())
            y0 = jnp.zeros(4) if layout == "array" else (zero,) * 4
            rates = array_rates if layout == "array" else cylinder.scaled_rates
            sol = diffrax.diffeqsolve(
                diffrax.ODETerm(rates), SOLVERS[args.solver](root_finder=root), 0.0, 1.5, None,
                y0, p, stepsize_controller=diffrax.PIDController(rtol=1e-6, atol=1e-6),
                max_steps=20_000, throw=False,
            )  # fmt: skip
            return sol.stats["num_steps"]

        return jax.jit(jax.vmap(one))

    rows = []
    for layout in ("array", "tuple"):
        for linear in ("lu", "small"):
            fn = make(layout, linear)
            steps = int(np.max(fn(params)))
            times = []
            for _ in range(args.repeats):
                start = time.perf_counter()
                jax.block_until_ready(fn(params))
                times.append(time.perf_counter() - start)
            t = float(np.median(times))
            rows.append({"layout": layout, "linear_solver": linear, "steps": steps,
                         "ns_per_member_step": 1e9 * t / steps / args.members})  # fmt: skip
    base = rows[0]["ns_per_member_step"]
    for row in rows:
        row["speedup_vs_array_lu"] = base / row["ns_per_member_step"]
        print(json.dumps(row))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
