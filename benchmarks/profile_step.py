"""Where the slot loop's per-step cost goes: one iteration of it against a bare solver step.

    .venv/bin/python -m benchmarks.profile_step [--width 256] [--members 2048]
        [--repeats 3] [--solvers FusedKvaerno3 FusedKvaerno4 ...] [--linear-solver cylinder]
        [--quick]

At one width W (slots of the loop, lanes of a `vmap`), the sweep's settings (t1 = 1.5 s,
rtol = atol = 1e-6, max_steps 2048, n_save 0, the solver and Newton linear solver as
given) and the four-parameter members (`lugre_jax.bench.members`), for each solver, ns per
lane and iteration (an iteration: one attempted step in each of the W lanes) of:

- `vector field`: one evaluation of the scaled vector field (`solve.term`);
- `step`: the solver's bare `step` (diffrax's `Kvaerno3`/`Kvaerno4`, or a fused one, built by
  `solve.make_solver`), `vmap`-ed, repeated at fixed mid-transient points: each lane's
  last accepted step (its start, size and solver state) in 64 controlled steps from rest;
- `step + controller`: the same step followed by diffrax's `PIDController.adapt_step_size`
  (`solve.make_controller`), each lane accepting or rejecting and going on from those
  points as `diffeqsolve` does: the slot loop's `attempt` without its metrics (its rejected
  steps included: for diffrax's Kvaerno3, whose root find iterates until it converges,
  `vmap` runs every lane for as many iterations as the slowest lane needs);
- `slot loop`: a worker's `Session` (`sweep.session`, batching "slots", W slots) solving
  `--members` members ordered by predicted cost as a sweep orders them, wall time ÷ the
  loop's iterations; this includes the online metrics, the step history, finalizing and
  refilling slots and preparing the queue;
- `chunks`: the chunked path (batching "chunks", W members per `vmap`-ed `diffeqsolve`
  with the sweep's metrics), wall time ÷ its iterations (each chunk runs for its slowest
  member's steps).

The first three are compiled `fori_loop`s of `--reps` iterations (dispatch amortized; a
vanishing multiple of each result is fed back so that nothing is hoisted); the two paths
are timed after a warm-up call. Medians of `--repeats`. The difference `slot loop` −
`step + controller` is what the loop's own book-keeping costs per step.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

import numpy as np

from lugre_jax.bench.members import four_param_members, median_time, sweep_config

SOLVERS = ("FusedKvaerno3", "FusedKvaerno4", "Kvaerno3", "Kvaerno4")
WARMUP_STEPS = 64  # controlled steps from rest to the bare step's mid-transient points
TINY = 1e-300  # feedback: changes no value, but each iteration depends on the last


def bare_parts(settings, members: dict, width: int, reps: int, repeats: int) -> dict:
    """ns per lane-iteration of the vector field, the bare step, and step + controller."""
    import jax
    import jax.numpy as jnp

    from lugre_jax.model import friction
    from lugre_jax.solver.batch import stack
    from lugre_jax.solver.slots import FIRST_STEP
    from lugre_jax.solver.solve import make_controller, make_solver, term

    structure, numbers = settings.structure(), settings.numbers()
    vector_field = term(friction.get(structure.friction))
    params = stack({k: v[:width] for k, v in members.items()})

    def parts(numbers):
        return make_solver(structure, numbers), make_controller(numbers)

    def start(p, numbers):
        solver, controller = parts(numbers)
        zero = jnp.zeros(())
        y0 = (zero,) * 4
        t_next, _ = controller.init(vector_field, zero, numbers.t1, y0, FIRST_STEP, p, solver.func,
                                    solver.error_order(vector_field))  # fmt: skip
        state = solver.init(vector_field, zero, t_next, y0, p)
        return (zero, t_next, (jnp.ones(()), jnp.ones(())), y0, state)

    def controlled(p, numbers, carry):
        """One attempted step and the controller's verdict, as diffeqsolve takes it."""
        solver, controller = parts(numbers)
        t_prev, t_next, inv, y, state = carry
        y1, error, _, state1, _ = solver.step(vector_field, t_prev, t_next, y, p, state, False)
        error = jax.tree.map(lambda e: jnp.where(jnp.isnan(e), jnp.inf, e), error)
        keep, t_prev1, t_next1, _, (inv0, inv1, _), _ = controller.adapt_step_size(
            t_prev, t_next, y, y1, p, error, solver.error_order(vector_field), (*inv, False)
        )
        t_next1 = jnp.minimum(t_next1, numbers.t1)
        return (t_prev1, t_next1, (inv0, inv1), pick(keep, y1, y), pick(keep, state1, state)), keep

    def pick(keep, a, b):
        return jax.tree.map(lambda u, v: jnp.where(keep, u, v), a, b)

    def nudge(carry, out):
        tiny = TINY * sum(jnp.sum(leaf) for leaf in jax.tree.leaves(out))
        return jax.tree.map(lambda c: c + tiny.astype(c.dtype), carry)

    def after_warmup(p, numbers):
        """The input of the last accepted step in `WARMUP_STEPS` from rest."""

        def body(_, both):
            carry, point = both
            carry1, keep = controlled(p, numbers, carry)
            return carry1, pick(keep, carry, point)

        carry = start(p, numbers)
        return jax.lax.fori_loop(0, WARMUP_STEPS, body, (carry, carry))[1]

    def field_loop(p, numbers, point):
        _, t, _, y, _ = point
        body = lambda _, y: nudge(y, vector_field.vf(t, y, p))  # noqa: E731
        return jax.lax.fori_loop(0, reps, body, y)

    def step_loop(p, numbers, point):
        solver, _ = parts(numbers)
        t_prev, t_next, _, y, state = point

        def body(_, y):
            return nudge(y, solver.step(vector_field, t_prev, t_next, y, p, state, False)[0])

        return jax.lax.fori_loop(0, reps, body, y)

    def controlled_loop(p, numbers, point):
        return jax.lax.fori_loop(0, reps, lambda _, c: controlled(p, numbers, c)[0], point)

    batched = lambda fn: jax.jit(jax.vmap(fn, in_axes=(0, None, 0)))  # noqa: E731
    point = jax.block_until_ready(jax.jit(jax.vmap(after_warmup, in_axes=(0, None)))(
        params, numbers))  # fmt: skip
    out = {}
    for name, fn in (("vector field", field_loop), ("step", step_loop),
                     ("step + controller", controlled_loop)):  # fmt: skip
        fn = batched(fn)
        seconds, _ = median_time(lambda fn=fn: jax.block_until_ready(fn(params, numbers, point)),
                                 repeats)  # fmt: skip
        out[name] = 1e9 * seconds / reps / width
    return out


def path_cost(settings, members: dict, width: int, batching: str, repeats: int) -> dict:
    """ns per lane-iteration of a worker's session on `members` (see the docstring)."""
    from lugre_jax.model.names import DEFAULTS
    from lugre_jax.sweep.queue import predicted_cost
    from lugre_jax.sweep.session import Rows, Session, SessionSpec

    n = len(next(iter(members.values())))
    order = np.argsort(-predicted_cost(members, DEFAULTS, n), kind="stable")
    values = {k: v[order] for k, v in members.items()}
    spec = SessionSpec(settings=settings, base=(), batching=batching, width=width, segment=n)
    session = Session(spec)

    def run():
        return Rows.concatenate([session.solve(order, values), session.finish()])

    seconds, rows = median_time(run, repeats)
    iterations = rows.slot_steps / width
    return {"ns": 1e9 * seconds / iterations / width, "iterations": iterations,
            "occupancy": rows.member_steps / rows.slot_steps,
            "members_per_s": n / seconds}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--width", type=int, default=256)
    parser.add_argument("--members", type=int, default=2048)
    parser.add_argument("--reps", type=int, default=500, help="iterations of a bare loop")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--solvers", nargs="+", default=SOLVERS[:2], choices=SOLVERS)
    parser.add_argument("--linear-solver", default="cylinder", choices=["cylinder", "small", "lu"])
    parser.add_argument("--quick", action="store_true", help="width 64, 256 members, 1 repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.width, args.members, args.reps, args.repeats = 64, 256, 100, 1

    from lugre_jax import runtime

    runtime.configure()
    members = four_param_members(args.members)
    default = sweep_config(args.members).simulation
    rows = []
    for solver in args.solvers:
        settings = dataclasses.replace(default, solver=solver, linear_solver=args.linear_solver)
        parts = bare_parts(settings, members, args.width, args.reps, args.repeats)
        slots = path_cost(settings, members, args.width, "slots", args.repeats)
        chunks = path_cost(settings, members, args.width, "chunks", args.repeats)
        row = {"solver": solver, "linear_solver": args.linear_solver, "width": args.width,
               "members": args.members, "ns_per_lane_iteration": {
                   **parts, "slot loop": slots["ns"], "chunks": chunks["ns"]},
               "slots": slots, "chunks": chunks}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nns per lane and iteration, width {args.width}, {args.members} members (× step)")
    lines = [("", *(r["solver"] for r in rows))]
    for name in rows[0]["ns_per_lane_iteration"]:
        costs = [r["ns_per_lane_iteration"] for r in rows]
        lines.append((name, *(f"{c[name]:.0f} ({c[name] / c['step']:.2f}×)" for c in costs)))
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    for line in lines:
        print("  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)))
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
