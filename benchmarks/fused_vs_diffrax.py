"""FusedKvaerno3 (the fused form of Kvaerno3) against diffrax's Kvaerno3, side by side.

    .venv/bin/python -m benchmarks.fused_vs_diffrax [--members 1024] [--rounds 4] [--cold 2]
        [--paths slots chunks] [--quick]

On the four-parameter members (`lugre_jax.bench.members`, t1 = 1.5 s, the sweep's settings
but for the solver), for each path (`slots`: the continuous slot loop, the sweep default;
`chunks`: vmapped `diffeqsolve` on cost-ordered chunks of 256):

- a worker's solve in this process (`lugre_jax.bench.solvers.engine`: the session over
  the cost-ordered queue, then the second pass for members out of steps), the solvers in
  alternating rounds (compiled before, exported and cached where `LUGRE_JAX_CACHE`
  allows): members/s, mean steps per member, lockstep (slot-steps ÷ the members' own
  steps), worst relative error of v(t1) against CVODES at rtol = atol = 1e-11;
- cold trace and compile of the path's solve (256 slots or members) in fresh processes
  with an empty cache, the solvers alternating (`--cold` processes each).

`--quick`: 64 members, the slot loop only, 1 round, 1 cold process each.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

SOLVERS = ("Kvaerno3", "FusedKvaerno3")
PATHS = ("slots", "chunks")

# Run in a fresh process: seconds to trace (jit + lower), then to compile, one solve.
COLD = r"""
import dataclasses, sys, time
import numpy as np
from lugre_jax import runtime
runtime.configure()
import jax, jax.numpy as jnp
from lugre_jax.bench.members import sweep_config
solver, path = sys.argv[1:3]
settings = dataclasses.replace(sweep_config(256).simulation, solver=solver)
structure, numbers = settings.structure(), settings.numbers()
spec = lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype)
start = time.perf_counter()
if path == "slots":
    from lugre_jax.solver import slot_loop, slots
    layout = slots.Layout(structure, width=256)
    queue = slots.make_queue({}, np.zeros(0, np.int64), layout)
    example = (jax.tree.map(spec, slots.empty_slots(layout)), jax.tree.map(spec, queue),
               numbers.example(), jax.ShapeDtypeStruct((), jnp.bool_))
    fn = slot_loop.build(layout)
else:
    from lugre_jax.model.params import Params, columns_example
    from lugre_jax.solver.member import member_metrics
    example = (columns_example((256,)), numbers.example())
    fn = lambda c, n: jax.vmap(lambda p: member_metrics(p, structure, n))(Params(**c))
lowered = jax.jit(fn).lower(*example)
traced = time.perf_counter()
lowered.compile()
print(traced - start, time.perf_counter() - traced)
"""


def cold(solver: str, path: str) -> tuple[float, float]:
    """(trace, compile) seconds of one solve in a fresh process with an empty cache."""
    from lugre_jax.runtime import worker_environment

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, LUGRE_JAX_CACHE=cache, **worker_environment())
        out = subprocess.run([sys.executable, "-c", COLD, solver, path], env=env, check=True,
                             capture_output=True, text=True)  # fmt: skip
    trace, compile_ = map(float, out.stdout.split()[-2:])
    return trace, compile_


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--cold", type=int, default=2)
    parser.add_argument("--paths", nargs="+", default=PATHS, choices=PATHS)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    if args.quick:
        args.members, args.rounds, args.cold, args.paths = 64, 1, 1, ["slots"]

    from lugre_jax import runtime

    runtime.configure()
    from lugre_jax.bench.members import T1, alternate, four_param_members, sweep_config
    from lugre_jax.bench.solvers import engine
    from lugre_jax.peers import cvodes

    n = args.members
    members = four_param_members(n)
    reference = cvodes.solve_members(members, t1=T1, rtol=1e-11, atol=1e-11)["v_end"]
    default = sweep_config(n).simulation
    names, runs, out = [], [], {}
    for path in args.paths:
        for solver in SOLVERS:
            run = engine(members, dataclasses.replace(default, solver=solver), path)
            v, lockstep, columns = run()  # compiles
            name = f"{path} {solver}"
            names.append(name)
            runs.append(run)
            error = float(np.max(np.abs(v / reference - 1)))
            out[name] = {"lockstep": lockstep, "mean_steps": float(columns["num_steps"].mean()),
                         "err_vs_reference_max": error}  # fmt: skip

    def timed(run):
        start = time.perf_counter()
        run()
        return time.perf_counter() - start

    seconds = alternate([lambda r=r: timed(r) for r in runs], args.rounds)
    for name, s in zip(names, seconds, strict=True):
        out[name].update(seconds=s, members_per_s=n / float(np.median(s)))
    for path in args.paths:
        k3, fused = (out[f"{path} {s}"]["seconds"] for s in SOLVERS)
        out[f"{path} fused_speedup_per_round"] = [k / f for k, f in zip(k3, fused, strict=True)]
    jobs = [(s, p) for p in args.paths for s in SOLVERS]
    colds = alternate([lambda j=j: cold(*j) for j in jobs], args.cold)
    for (solver, path), c in zip(jobs, colds, strict=True):
        out[f"{path} {solver}"]["cold_trace_s"] = [t for t, _ in c]
        out[f"{path} {solver}"]["cold_compile_s"] = [x for _, x in c]
    out["members"] = n
    out["load_average"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    print(f"\n{n} members, medians: members/s, lockstep, mean steps, worst error; cold s")
    for name in names:
        r = out[name]
        print(f"{name:>22}: {r['members_per_s']:7.0f} /s  lockstep {r['lockstep']:.2f}  "
              f"{r['mean_steps']:6.0f} steps  err {r['err_vs_reference_max']:.1e}  "
              f"trace {np.median(r['cold_trace_s']):5.1f} s  "
              f"compile {np.median(r['cold_compile_s']):5.1f} s")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
