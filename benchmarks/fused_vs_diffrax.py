"""FusedKvaerno3 (the sweep default) against diffrax's Kvaerno3, side by side.

    .venv/bin/python -m benchmarks.fused_vs_diffrax [--rounds 4] [--cold 2]

On the bench's 1024 members (four-parameter ranges, t1 = 1.5 s, cost-ordered chunks of 256,
the sweep defaults but for the solver):
- the engine's solve in this process, the two solvers in alternating rounds (as sweeps run
  it: exported and persistently cached where `LUGRE_JAX_CACHE` allows): members/s, mean
  steps, lockstep, worst v(t1) error against CVODES at 1e-11;
- cold trace + compile of one 256-member batch solve in fresh processes with an empty
  cache, alternating the solvers (`--cold` processes each).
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

_COLD = r"""
import time
from lugre_jax import runtime
runtime.configure()
import dataclasses
from lugre_jax.bench.members import sweep_config
from lugre_jax.solver.compiled import _columns
from lugre_jax.solver.member import run_member
from lugre_jax.model.params import Params
import jax
settings = dataclasses.replace(sweep_config(256).simulation, solver={solver!r})
start = time.perf_counter()
lowered = jax.jit(lambda c: jax.vmap(lambda p: run_member(p, settings))(Params(**c))).lower(
    _columns((256,)))
traced = time.perf_counter()
lowered.compile()
print(traced - start, time.perf_counter() - traced)
"""


def _cold(solver: str) -> tuple[float, float]:
    from lugre_jax.sweep.executors import worker_environment

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, LUGRE_JAX_CACHE=cache, **worker_environment())
        out = subprocess.run([sys.executable, "-c", _COLD.format(solver=solver)], env=env,
                             check=True, capture_output=True, text=True)  # fmt: skip
    trace, compile_ = map(float, out.stdout.split()[-2:])
    return trace, compile_


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--cold", type=int, default=2)
    args = parser.parse_args(argv)

    from lugre_jax import runtime

    runtime.configure()
    from lugre_jax.bench.members import T1, alternate, four_param_members, sweep_config
    from lugre_jax.bench.solvers import engine
    from lugre_jax.peers import cvodes

    n = 1024
    members = four_param_members(n)
    reference = cvodes.solve_members(members, t1=T1, rtol=1e-11, atol=1e-11)["v_end"]
    default = sweep_config(n).simulation
    runs, out = [], {}
    for solver in SOLVERS:
        run = engine(members, dataclasses.replace(default, solver=solver), 256, "cost")
        v, lockstep = run()  # compiles
        runs.append(run)
        out[solver] = {"lockstep": lockstep, "err_vs_reference_max":
                       float(np.max(np.abs(v / reference - 1)))}  # fmt: skip

    def timed(run):
        start = time.perf_counter()
        run()
        return time.perf_counter() - start

    seconds = alternate([lambda r=r: timed(r) for r in runs], args.rounds)
    for solver, s in zip(SOLVERS, seconds, strict=True):
        out[solver].update(seconds=s, members_per_s=n / float(np.median(s)))
    out["fused_speedup_per_round"] = [k / f for k, f in zip(*seconds, strict=True)]
    cold = alternate([lambda s=s: _cold(s) for s in SOLVERS], args.cold)
    for solver, c in zip(SOLVERS, cold, strict=True):
        out[solver]["cold_trace_s"] = [t for t, _ in c]
        out[solver]["cold_compile_s"] = [x for _, x in c]
    out["load_average"] = os.getloadavg()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
