"""How much a second process adds on this machine: one process alone against two at once.

    .venv/bin/python -m benchmarks.core_scaling [--members 1024] [--rounds 3] [--quick]
        [--out results/bench/core_scaling.json]

For the engine (a sweep worker's solve: the slot loop of 256 slots at the sweep defaults,
warm, `lugre_jax.bench.solvers.engine`) and for the CVODES peer (rtol 1e-7), each round
runs one process alone, pinned to core 1, then two at once, pinned to cores 0 and 1, on the
same members; each process reports its own members/s after a warm-up. The rounds alternate
engine and CVODES, so both see the same background load. Printed: the per-process rates
and the scaling (two processes' total ÷ one alone), medians over rounds.

Why: on a 2-vCPU virtual machine the two vCPUs may share a physical core or memory
bandwidth with each other or with other tenants, so "2 processes" need not mean 2× one, for
any solver; the end-to-end comparison against CVODES on 2 processes depends on it.

`--quick`: 64 members, 1 round.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from lugre_jax.sweep.provenance import provenance


def _engine_rate(n: int) -> float:
    from lugre_jax import runtime

    runtime.configure()
    from lugre_jax.bench.members import four_param_members, sweep_config
    from lugre_jax.bench.solvers import engine

    run = engine(four_param_members(n), sweep_config(n).simulation)
    run()
    start = time.perf_counter()
    run()
    return n / (time.perf_counter() - start)


def _cvodes_rate(n: int) -> float:
    from lugre_jax.bench.members import four_param_members
    from lugre_jax.peers import cvodes

    members = four_param_members(n)
    cvodes.solve_members({k: v[:16] for k, v in members.items()})
    start = time.perf_counter()
    cvodes.solve_members(members, t1=1.5, rtol=1e-7, atol=1e-7)
    return n / (time.perf_counter() - start)


def _spawn(which: str, n: int, core: int) -> subprocess.Popen:
    from lugre_jax.runtime import worker_environment

    command = ["taskset", "-c", str(core), sys.executable, "-m", "benchmarks.core_scaling",
               "--child", which, "--members", str(n)]  # fmt: skip
    env = dict(os.environ, **worker_environment())
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, text=True)


def _rates(which: str, n: int, cores: list[int]) -> list[float]:
    procs = [_spawn(which, n, core) for core in cores]
    return [float(p.communicate()[0].strip().splitlines()[-1]) for p in procs]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="64 members, 1 round")
    parser.add_argument("--out", type=Path, help="also write the summary and rounds here (JSON)")
    parser.add_argument("--child", choices=["engine", "cvodes"], help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.quick:
        args.members, args.rounds = 64, 1
    if args.child:
        print(_engine_rate(args.members) if args.child == "engine" else _cvodes_rate(args.members))
        return 0
    results = {w: {"alone": [], "each_of_two": [], "scaling": []} for w in ("engine", "cvodes")}
    rounds = []
    for _ in range(args.rounds):
        for which in ("engine", "cvodes"):
            (alone,) = _rates(which, args.members, [1])
            two = _rates(which, args.members, [0, 1])
            r = results[which]
            r["alone"].append(alone)
            r["each_of_two"].append(float(np.mean(two)))
            r["scaling"].append(sum(two) / alone)
            rounds.append({"solver": which, "alone": alone, "two": two})
            print(json.dumps(rounds[-1]), flush=True)
    summary = {w: {k: float(np.median(v)) for k, v in r.items()} for w, r in results.items()}
    summary["members"] = args.members
    summary["load_average"] = os.getloadavg()
    print(json.dumps(summary, indent=1))
    if args.out is not None:
        args.out.write_text(json.dumps({"summary": summary, "rounds": rounds, **provenance()},
                                       indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
