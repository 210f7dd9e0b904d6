"""Jacobian reuse in the slot loop (`SolverSettings.jacobian_reuse`) against a new Jacobian
every step: a work-precision measurement on the bench's members.

    .venv/bin/python -m benchmarks.jacobian_reuse [--members 1024] [--reuse 0 1 3 10]
        [--tolerances 1e-5 1e-6 1e-7] [--rounds 3] [--solver FusedKvaerno4] [--out FILE]

For each `jacobian_reuse` value (0: a new Jacobian every step, the default) and tolerance
(rtol = atol, traced: one compile per value), one process solves the four-parameter
members as a worker does (`lugre_jax.bench.solvers.engine`: the cost-ordered queue, 256
slots, then the second pass for members out of steps): the worst and median relative
error of v(t1) against CVODES at rtol = atol = 1e-12, the attempted steps per member, the
members sent to the second pass, and the time, in alternating rounds (rotated), as the
median of each round's ratio to `--reuse`'s first value at the same tolerance.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import numpy as np

from lugre_jax.bench.members import T1, alternate, four_param_members, median_time, sweep_config


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", type=int, default=1024)
    parser.add_argument("--reuse", type=int, nargs="+", default=[0, 1, 3, 10])
    parser.add_argument("--tolerances", type=float, nargs="+", default=[1e-5, 1e-6, 1e-7])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--solver", default="FusedKvaerno4")
    parser.add_argument("--out", help="write the rows as JSON here")
    parser.add_argument("--quick", action="store_true", help="64 members, 1 round")
    args = parser.parse_args(argv)
    if args.quick:
        args.members, args.rounds = 64, 1

    from lugre_jax import runtime

    runtime.configure()
    from lugre_jax.bench.solvers import REFERENCE_TOL, engine
    from lugre_jax.peers import cvodes
    from lugre_jax.solver.status import Status

    n = args.members
    members = four_param_members(n)
    reference = cvodes.solve_members(members, t1=T1, rtol=REFERENCE_TOL,
                                     atol=REFERENCE_TOL)["v_end"]  # fmt: skip
    default = dataclasses.replace(sweep_config(n).simulation, solver=args.solver)
    runs, rows = {}, []
    for reuse in args.reuse:
        for tol in args.tolerances:
            settings = dataclasses.replace(default, rtol=tol, atol=tol, jacobian_reuse=reuse)
            runs[reuse, tol] = engine(members, settings)
            v, lockstep, columns = runs[reuse, tol]()  # its compile, for the first tolerance
            err = np.abs(v / reference - 1)
            # The second pass solves a member again from rest: its count is the whole run's.
            attempts = columns["num_steps"]
            rows.append({"reuse": reuse, "tol": tol, "err_max": float(err.max()),
                         "err_median": float(np.median(err)),
                         "attempts_per_member": float(np.mean(attempts)),
                         "second_pass": int(np.sum(attempts > settings.max_steps)),
                         "lockstep": lockstep,
                         "ok": int(np.sum(columns["status"] == Status.OK))})  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    keys = list(runs)
    timed = [lambda k=k: median_time(runs[k], 1, warmup=False)[0] for k in keys]
    times = dict(zip(keys, alternate(timed, args.rounds, rotate=True), strict=True))
    for row in rows:
        key, base = (row["reuse"], row["tol"]), (args.reuse[0], row["tol"])
        ratios = [b / t for b, t in zip(times[base], times[key], strict=True)]
        row.update(seconds=float(np.median(times[key])),
                   members_per_s=n / float(np.median(times[key])),
                   speedup=float(np.median(ratios)), speedups=ratios)  # fmt: skip
        print(json.dumps(row), flush=True)
    load = os.getloadavg()
    print(f"load average {load[0]:.2f}")
    if args.out:
        with open(args.out, "w") as file:
            json.dump({"members": n, "solver": args.solver, "rows": rows, "load_average": load},
                      file, indent=1)  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
