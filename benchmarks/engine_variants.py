"""Members/s and accuracy of variants of the engine's settings, in one warm process.

    .venv/bin/python -m benchmarks.engine_variants [--members 1024] [--rounds 3] [--quick]

The four-parameter members (`lugre_jax.bench.members`, t1 = 1.5 s), each variant solved as
a sweep's worker solves them (`lugre_jax.bench.solvers.engine`: the slot loop over the
cost-ordered queue, then the second pass for members out of steps), all compiled first,
then timed in alternating rounds (medians). Variants of the sweep defaults (FusedKvaerno4,
rtol = atol = 1e-6, PI control 0.3/0.3, κ 0.1, 256 slots, 32 finalized at once,
max_steps 2048): tolerance, step-size control and κ (numbers: the same compiled loop),
the number of slots, the slots finalized at once, the step budget and the solver (new
compiles). Accuracy: the worst relative error of v(t1) against CVODES at rtol = atol =
1e-11. Also the lockstep (slot-steps ÷ the members' own steps)
and the members' mean steps (attempted, rejected ones included).

`--quick`: 32 members, 1 round, only the variants that need no compile of their own.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time

import numpy as np

# Changes from the sweep defaults; "width" is the slot count, the rest `SolverSettings`.
# `compile`: whether the variant changes the structure (needs a compiled loop of its own).
VARIANTS = [
    ({}, False),
    ({"rtol": 3e-6, "atol": 3e-6}, False),
    ({"rtol": 1e-5, "atol": 1e-5}, False),
    ({"pcoeff": 0.0, "icoeff": 1.0}, False),  # diffrax's default I-control
    ({"kappa": 0.01}, False),  # diffrax's κ
    ({"width": 64}, True),
    ({"width": 128}, True),
    ({"width": 512}, True),
    ({"lanes": 16}, True),  # slots finalized at once (the default: 32)
    ({"max_steps": 4096}, True),
    ({"solver": "FusedKvaerno3"}, True),
    ({"solver": "FusedKvaerno5"}, True),
    ({"solver": "Kvaerno5"}, True),
]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    variants = VARIANTS
    if args.quick:
        args.members, args.rounds = 32, 1
        variants = [v for v in VARIANTS if not v[1]]

    from lugre_jax import runtime

    runtime.configure()
    from lugre_jax.bench.members import T1, alternate, four_param_members, sweep_config
    from lugre_jax.bench.solvers import engine
    from lugre_jax.peers import cvodes

    n = args.members
    members = four_param_members(n)
    reference = cvodes.solve_members(members, t1=T1, rtol=1e-11, atol=1e-11)["v_end"]
    default = sweep_config(n).simulation
    rows, runs = [], []
    for change, _ in variants:
        change = dict(change)
        width = change.pop("width", 256)
        lanes = change.pop("lanes", None)
        run = engine(members, dataclasses.replace(default, **change), width=width, lanes=lanes)
        v, lockstep, columns = run()  # compiles
        runs.append(run)
        error = float(np.nanmax(np.abs(v / reference - 1)))
        if lanes is not None:
            change["lanes"] = lanes
        rows.append({"variant": {**change, "width": width} if width != 256 else change,
                     "lockstep": lockstep, "err_vs_reference_max": error,
                     "steps_mean": float(np.mean(columns["num_steps"]))})  # fmt: skip

    def timed(run):
        start = time.perf_counter()
        run()
        return time.perf_counter() - start

    for row, seconds in zip(rows, alternate([lambda r=r: timed(r) for r in runs], args.rounds),
                            strict=True):  # fmt: skip
        row.update(seconds=seconds, members_per_s=n / float(np.median(seconds)))
        print(json.dumps(row))
    base = rows[0]["members_per_s"]
    print(f"\n{n} members; members/s (× the defaults), lockstep, mean steps, worst v(t1) error")
    for row in rows:
        name = ", ".join(f"{k}={v}" for k, v in row["variant"].items()) or "sweep defaults"
        print(f"{name:>24}: {row['members_per_s']:7.0f} ({row['members_per_s'] / base:.2f}×)  "
              f"lockstep {row['lockstep']:.2f}  steps {row['steps_mean']:.0f}  "
              f"err {row['err_vs_reference_max']:.1e}")  # fmt: skip
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
