"""Robust design with exact gradients against a gradient-free optimiser on the same
sample-average approximation, and what one iteration costs against a sweep.

    .venv/bin/python -m benchmarks.robust_design [--config sweeps/robust_throttle.toml]
        [--members N] [--vars NAME:LOW:HIGH ...] [--out results/bench/robust_design.json]
        [--quick]

`--vars` adds design variables to the config's (started at their base value), to see how
each optimiser scales with their number.

1. The gradient design: SLSQP with the exact SAA gradients (`studies.robust.optimise`),
   from the config's start: its objective, members solved, wall time.
2. The baseline: SciPy's COBYLA on the *same* common members and the same smoothed
   objective and constraints (no gradients), from the same start, until its feasible
   objective comes within 1 % of the gradient design's (or 200 evaluations): members
   solved and wall time to get there.
3. One iteration: a warm batched solve of the members at the design, with the
   sensitivities to the design variables, against `lugre-jax sweep` of the same members
   with `[sensitivity] wrt` = the design variables (its run.json solve seconds and its
   whole process), on the same local worker pool size.

All in one process on one warm worker pool (the compile is paid before any timing).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

from lugre_jax import runtime
from lugre_jax.studies import robust
from lugre_jax.studies.design import load_design
from lugre_jax.sweep.engine import make_executor
from lugre_jax.sweep.provenance import cpu_model
from lugre_jax.sweep.uncertainty import json_safe

ROOT = Path(__file__).resolve().parents[1]


def _sweep_config(config: robust.RobustConfig, design: dict, path: Path) -> Path:
    """The sweep of the study's members at `design`, with the study's sensitivities."""
    raw = tomllib.loads(Path(config.path).read_text())
    lines = ["[sweep]", f'method = "{config.uncertainty.method}"', f"n = {config.members}",
             f"seed = {config.seed}", "[base]"]  # fmt: skip
    lines += [f"{k} = {v!r}" for k, v in {**raw.get("base", {}), **design}.items()]
    for name, table in raw["params"].items():
        lines.append(f"[params.{name}]")
        lines += [f"{k} = {json.dumps(v)}" for k, v in table.items()]
    if "correlation" in raw:
        lines += ["[correlation]", f"pairs = {json.dumps(raw['correlation']['pairs'])}"]
    # Gates within the shortest stroke of the design (V0 at its bound): their positions
    # are numbers of the same compiled solve, and the sweep refuses gates beyond a stroke.
    simulation = {**raw.get("simulation", {}), "gates": [[0.01, 0.05]]}
    lines += ["[simulation]"] + [f"{k} = {json.dumps(v)}" for k, v in simulation.items()]
    lines += ["[sensitivity]", f"metrics = {json.dumps(list(config.metrics()))}",
              f"wrt = {json.dumps(list(config.names))}"]  # fmt: skip
    path.write_text("\n".join(lines) + "\n")
    return path


def _first_within(problem: robust.Problem, goal: float) -> int | None:
    """The number of evaluations after which a feasible objective within 1 % of `goal`
    had been seen (in the order they were made), or None."""
    for count, out in enumerate(problem.evaluations, start=1):
        if problem.feasible(out) and out["f"] <= goal + 0.01 * abs(goal):
            return count
    return None


def _cobyla(problem: robust.Problem, x0: np.ndarray, limit: int) -> dict:
    from scipy.optimize import minimize

    config = problem.config
    started = time.perf_counter()

    def objective(x):
        return problem.evaluate(np.clip(x, 0, 1))["f"]

    constraints = [{"type": "ineq", "fun": lambda x, j=j: problem.evaluate(np.clip(x, 0, 1))[
        "probabilities"][j] - config.constraints[j].probability}
        for j in range(len(config.constraints))]  # fmt: skip
    minimize(objective, x0, method="COBYLA", bounds=[(0, 1)] * len(x0), constraints=constraints,
             options={"maxiter": limit, "rhobeg": 0.1})  # fmt: skip
    best = min((o for o in problem.cache.values() if problem.feasible(o)),
               key=lambda o: o["f"], default=None)  # fmt: skip
    return {"evaluations": len(problem.evaluations),
            "best_objective": None if best is None else best["statistic"],
            "best_f": None if best is None else best["f"],
            "seconds": time.perf_counter() - started}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=ROOT / "sweeps" / "robust_throttle.toml")
    parser.add_argument("--members", type=int)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--vars", nargs="*", default=[], metavar="NAME:LOW:HIGH")
    parser.add_argument("--quick", action="store_true", help="128 members, 60 COBYLA steps")
    args = parser.parse_args(argv)
    runtime.configure()
    config = load_design(args.config)
    members = 128 if args.quick else (args.members or config.members)
    if members != config.members:
        import dataclasses

        config = dataclasses.replace(config, members=members, uncertainty=dataclasses.replace(
            config.uncertainty, n=members))  # fmt: skip
    if args.vars:
        import dataclasses

        base = config.uncertainty.base_values()
        extra = []
        for spec in args.vars:
            name, low, high = spec.split(":")
            extra.append(robust.Variable(name, float(low), float(high), base[name]))
        config = dataclasses.replace(config, variables=config.variables + tuple(extra))
    workers = config.uncertainty.execution.workers
    executor = make_executor(workers, spec=robust.spec_of(config, config.uncertainty))
    try:
        sample = robust.Sample(config, config.uncertainty, executor, workers)
        x0 = np.array([v.to_unit(v.start) for v in config.variables])
        robust.Problem(config, sample).evaluate(x0)  # warm: compile, worker start
        sample.solved = 0
        problem = robust.Problem(config, sample)
        started = time.perf_counter()
        best_x, iterates, message = robust.optimise(problem)
        gradient = {"objective": problem.evaluate(best_x)["statistic"],
                    "f": problem.evaluate(best_x)["f"], "design": problem.design(best_x),
                    "evaluations": len(problem.evaluations), "members_solved": sample.solved,
                    "seconds": time.perf_counter() - started, "iterations": len(iterates),
                    "optimizer": message}  # fmt: skip
        print(f"gradient (SLSQP): objective {gradient['objective']:.5g} after "
              f"{gradient['evaluations']} evaluations ({gradient['members_solved']} members, "
              f"{gradient['seconds']:.1f} s)")  # fmt: skip
        baseline_problem = robust.Problem(config, sample)
        baseline_problem.scale = problem.scale  # the same scaled objective
        baseline_problem.taus = problem.taus
        cobyla = _cobyla(baseline_problem, x0, 60 if args.quick else 200)
        # Both against the better of the two final designs: evaluations (× members) until
        # a feasible objective within 1 % of it had been seen.
        goal = min(f for f in (gradient["f"], cobyla["best_f"]) if f is not None)
        for entry, run in ((gradient, problem), (cobyla, baseline_problem)):
            count = _first_within(run, goal)
            entry["evaluations_to_within_1pct"] = count
            entry["members_to_within_1pct"] = None if count is None else count * members
        print(f"COBYLA: objective {cobyla['best_objective']} after {cobyla['evaluations']} "
              f"evaluations; within 1 % of the better design after: gradient "
              f"{gradient['evaluations_to_within_1pct']}, COBYLA "
              f"{cobyla['evaluations_to_within_1pct']} evaluations")  # fmt: skip
        design = gradient["design"]
        timings = []
        for _ in range(3):
            t = time.perf_counter()
            sample.solve(design)
            timings.append(time.perf_counter() - t)
        iteration = float(np.median(timings))
    finally:
        executor.close()
    with tempfile.TemporaryDirectory() as tmp:
        path = _sweep_config(config, design, Path(tmp) / "sweep.toml")
        lugre = Path(sys.executable).with_name("lugre-jax")
        walls, solves = [], []
        for turn in range(4):  # the first compiles (a new solve for the CLI's workers)
            out = Path(tmp) / f"out{turn}"
            t = time.perf_counter()
            command = [str(lugre), "sweep", str(path), "--out", str(out), "--no-progress",
                       "--workers", str(workers)]  # fmt: skip
            subprocess.run(command, check=True, stdout=subprocess.DEVNULL)
            if turn:
                walls.append(time.perf_counter() - t)
                solves.append(json.loads((out / "run.json").read_text())["solve_seconds"])
    sweep = {"wall": float(np.median(walls)), "solve": float(np.median(solves))}
    result = {
        "cpu": cpu_model(), "members": members, "workers": workers,
        "variables": list(config.names), "gradient": gradient,
        "cobyla": cobyla,
        "members_ratio": (cobyla["members_to_within_1pct"] / gradient["members_to_within_1pct"]
                          if cobyla["members_to_within_1pct"]
                          and gradient["members_to_within_1pct"] else None),
        "iteration_seconds": iteration, "sweep_solve_seconds": sweep["solve"],
        "sweep_wall_seconds": sweep["wall"],
        "iteration_over_sweep_solve": iteration / sweep["solve"],
        "iteration_over_sweep_wall": iteration / sweep["wall"],
    }  # fmt: skip
    print(f"one iteration {iteration:.2f} s; the sweep of the same members: solve "
          f"{sweep['solve']:.2f} s, whole process {sweep['wall']:.2f} s "
          f"(ratios {result['iteration_over_sweep_solve']:.2f}, "
          f"{result['iteration_over_sweep_wall']:.2f})")  # fmt: skip
    if result["members_ratio"]:
        print(f"COBYLA ÷ gradient, members solved to come within 1 %: "
              f"{result['members_ratio']:.2f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(json_safe(result), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
