"""Where the slot loop's per-step cost goes: one iteration of it against a bare solver step.

    .venv/bin/python -m benchmarks.profile_step [--width 256] [--members 2048]
        [--repeats 3] [--solvers FusedKvaerno3 FusedKvaerno4 ...] [--linear-solver cylinder]
        [--jacobian-reuse 0 10 ...] [--quick]

At one width W (slots of the loop, lanes of a `vmap`), the sweep's settings (t1 = 1.5 s,
rtol = atol = 1e-6, max_steps 2048, n_save 0, the solver and Newton linear solver as
given) and the four-parameter members (`lugre_jax.bench.members`), for each solver, ns per
lane and iteration (an iteration: one attempted step in each of the W lanes) of:

- `vector field`: one evaluation of the scaled vector field (`solve.term`);
- `step`: the solver's bare `step` (diffrax's `Kvaerno3`/`Kvaerno4`, or a fused one, built by
  `solve.make_solver`), `vmap`-ed, repeated at fixed mid-transient points: each lane's
  last accepted step (its start, size and solver state) in 64 controlled steps from rest
  (with `--jacobian-reuse`, as the slot loop runs it: with its kept Jacobian, none built);
- `step + controller`: the same step followed by diffrax's `PIDController.adapt_step_size`
  (`solve.make_controller`), each lane accepting or rejecting and going on from those
  points as `diffeqsolve` does: the slot loop's `attempt` without its metrics (its rejected
  steps included: for diffrax's Kvaerno3, whose root find iterates until it converges,
  `vmap` runs every lane for as many iterations as the slowest lane needs);
- `slot loop`: a worker's `Session` (`execution.session`, W slots) solving
  `--members` members ordered by predicted cost as a sweep orders them, wall time ÷ the
  loop's iterations; this includes the online metrics, the step history, finalizing and
  refilling slots and preparing the queue;
- `chunks`: the chunked path (`lugre_jax.bench.solvers.Chunks`, W members per `vmap`-ed
  `diffeqsolve` with the sweep's metrics), wall time ÷ its iterations (each chunk runs for
  its slowest member's steps).

And per step (`per_step`), for each solver (and `jacobian_reuse` value):

- `evaluations per attempt`: vector-field evaluations of one attempted step, counted on
  its trace (a Jacobian counts one per state: `jax.jacfwd`'s directional derivatives),
  with reuse the Jacobians as often as they were built;
- `attempts per accepted`: from W members' controlled steps from rest to t1 (as
  `diffeqsolve` takes them), and so `evaluations per accepted` step;
- `floor ns per accepted step`: those evaluations × the vector field's ns, what a step
  would cost were it nothing but its evaluations;
- `ns per member step`: the slot loop's wall time ÷ the members' own attempted steps
  (its ns per lane-iteration ÷ occupancy), and per accepted step.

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
    from lugre_jax.solver import step
    from lugre_jax.solver.batch import stack
    from lugre_jax.solver.solve import make_controller, make_solver, term

    structure, numbers = settings.structure(), settings.numbers()
    vector_field = term(friction.get(structure.friction))
    params = stack({k: v[:width] for k, v in members.items()})

    def parts(numbers):
        return make_solver(structure, numbers), make_controller(numbers)

    def start(p, numbers):
        t_next, state = step.start(*parts(numbers), vector_field, p, numbers.t1)
        zero = jnp.zeros(())
        return (zero, t_next, (jnp.ones(()), jnp.ones(())), (zero,) * 4, state)

    def controlled(p, numbers, carry):
        """One attempted step and the controller's verdict, as diffeqsolve takes it."""
        t_prev, t_next, inv, y, state = carry
        keep, t_prev1, t_next1, inv1, y1, state1, _ = step.attempt(
            *parts(numbers), vector_field, t_prev, t_next, inv, y, state, p)
        t_next1 = jnp.minimum(t_next1, numbers.t1)
        return (t_prev1, t_next1, inv1, pick(keep, y1, y), pick(keep, state1, state)), keep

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
        # With reuse, the step as the slot loop runs it: with the kept Jacobian, none built.
        solver = make_solver(structure, numbers, in_loop=True)
        t_prev, t_next, _, y, state = point

        def body(_, y):
            return nudge(y, solver.step(vector_field, t_prev, t_next, y, p, state, False)[0])

        return jax.lax.fori_loop(0, reps, body, y)

    def controlled_loop(p, numbers, point):
        return jax.lax.fori_loop(0, reps, lambda _, c: controlled(p, numbers, c)[0], point)

    def counted_run(p, numbers):
        """Controlled steps from rest to t1: attempts, accepted steps, Jacobians built."""
        reuse = structure.jacobian_reuse > 0

        def more(c):
            return (c[0][0] < numbers.t1) & (c[1] < settings.max_steps)

        def body(c):
            carry, attempts, accepted, built = c
            carry1, keep = controlled(p, numbers, carry)
            # With reuse, a state whose Jacobian is one attempt old was built for this step.
            fresh = (controlled_state(p, numbers, carry).age == 1) if reuse else True
            return carry1, attempts + 1, accepted + keep, built + fresh

        zero = jnp.zeros((), jnp.int64)
        return jax.lax.while_loop(more, body, (start(p, numbers), zero, zero, zero))[1:]

    def controlled_state(p, numbers, carry):
        solver, _ = parts(numbers)
        t_prev, t_next, _, y, state = carry
        return solver.step(vector_field, t_prev, t_next, y, p, state, False)[3]

    batched = lambda fn: jax.jit(jax.vmap(fn, in_axes=(0, None, 0)))  # noqa: E731
    point = jax.block_until_ready(jax.jit(jax.vmap(after_warmup, in_axes=(0, None)))(
        params, numbers))  # fmt: skip
    attempts, accepted, built = (np.asarray(a, float) for a in jax.jit(jax.vmap(
        counted_run, in_axes=(0, None)))(params, numbers))  # fmt: skip
    chord, jacobian = evaluations(structure, numbers, vector_field, point, params)
    per_accepted = (chord * attempts.sum() + jacobian * built.sum()) / accepted.sum()
    out = {"evaluations_per_attempt": chord + jacobian * built.sum() / attempts.sum(),
           "attempts_per_accepted": attempts.sum() / accepted.sum(),
           "evaluations_per_accepted": per_accepted}  # fmt: skip
    for name, fn in (("vector field", field_loop), ("step", step_loop),
                     ("step + controller", controlled_loop)):  # fmt: skip
        fn = batched(fn)
        seconds, _ = median_time(lambda fn=fn: jax.block_until_ready(fn(params, numbers, point)),
                                 repeats)  # fmt: skip
        out[name] = 1e9 * seconds / reps / width
    out["floor"] = per_accepted * out["vector field"]  # ns per accepted step: evaluations only
    return out


def evaluations(structure, numbers, vector_field, point, params) -> tuple[int, int]:
    """Vector-field evaluations of one attempted step of the slot loop, counted on its
    trace: those of the chord iterations, and those of a Jacobian (`jax.jacfwd`: one
    directional derivative per state, each about one evaluation's work)."""
    import jax

    from lugre_jax.solver.solve import make_solver

    solver = make_solver(structure, numbers)
    calls = []

    class Counting:
        def vf(self, t, y, args):
            calls.append(1)
            return vector_field.vf(t, y, args)

    t_prev, t_next, _, y, state = jax.tree.map(lambda a: a[0], point)
    p = jax.tree.map(lambda a: a[0], params)
    jax.eval_shape(lambda: solver.step(Counting(), t_prev, t_next, y, p, state, False))
    # Not counted: the Jacobian, traced as one call, and f after a jump, which XLA removes
    # where `made_jump` is False at trace time (the slot loop; diffeqsolve traces it).
    return len(calls) - 2, len(y)


def path_cost(settings, members: dict, width: int, batching: str, repeats: int) -> dict:
    """ns per lane-iteration of a worker's session on `members` (see the docstring)."""
    from lugre_jax.bench.solvers import Chunks
    from lugre_jax.execution.session import Rows, Session, SessionSpec
    from lugre_jax.model.names import DEFAULTS
    from lugre_jax.sweep.queue import predicted_cost

    n = len(next(iter(members.values())))
    order = np.argsort(-predicted_cost(members, DEFAULTS, n), kind="stable")
    values = {k: v[order] for k, v in members.items()}
    spec = SessionSpec(settings=settings, base=(), width=width, segment=n)
    session = (Session if batching == "slots" else Chunks)(spec)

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
    parser.add_argument("--jacobian-reuse", type=int, nargs="+", default=[0],
                        help="settings.jacobian_reuse values to profile (fused solvers)")
    parser.add_argument("--quick", action="store_true", help="width 64, 256 members, 1 repeat")
    args = parser.parse_args(argv)
    if args.quick:
        args.width, args.members, args.reps, args.repeats = 64, 256, 100, 1

    from lugre_jax import runtime

    runtime.configure()
    members = four_param_members(args.members)
    default = sweep_config(args.members).simulation
    rows = []
    cases = [(solver, reuse) for solver in args.solvers
             for reuse in (args.jacobian_reuse if solver.startswith("Fused") else [0])]
    for solver, reuse in cases:
        settings = dataclasses.replace(default, solver=solver, linear_solver=args.linear_solver,
                                       jacobian_reuse=reuse)  # fmt: skip
        parts = bare_parts(settings, members, args.width, args.reps, args.repeats)
        counts = {k: parts.pop(k) for k in ("evaluations_per_attempt", "attempts_per_accepted",
                                            "evaluations_per_accepted")}  # fmt: skip
        slots = path_cost(settings, members, args.width, "slots", args.repeats)
        chunks = path_cost(settings, members, args.width, "chunks", args.repeats)
        # ns per member-step: the slot loop's wall time ÷ the members' own attempted steps,
        # and per accepted step (× attempts per accepted step of the controlled runs).
        per_attempt = slots["ns"] / slots["occupancy"]
        counts["ns_per_member_step"] = per_attempt
        counts["ns_per_accepted_member_step"] = per_attempt * counts["attempts_per_accepted"]
        counts["floor_ns_per_accepted_step"] = parts.pop("floor")
        name = solver if not reuse else f"{solver} reuse {reuse}"
        row = {"solver": name, "linear_solver": args.linear_solver, "width": args.width,
               "members": args.members, "ns_per_lane_iteration": {
                   **parts, "slot loop": slots["ns"], "chunks": chunks["ns"]},
               "per_step": counts, "slots": slots, "chunks": chunks}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"\nns per lane and iteration, width {args.width}, {args.members} members (× step)")
    lines = [("", *(r["solver"] for r in rows))]
    for name in rows[0]["ns_per_lane_iteration"]:
        costs = [r["ns_per_lane_iteration"] for r in rows]
        lines.append((name, *(f"{c[name]:.0f} ({c[name] / c['step']:.2f}×)" for c in costs)))
    for name in rows[0]["per_step"]:
        lines.append((name.replace("_", " "), *(f"{r['per_step'][name]:.2f}" for r in rows)))
    widths = [max(len(line[i]) for line in lines) for i in range(len(lines[0]))]
    for line in lines:
        print("  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)))
    print(f"load average {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
