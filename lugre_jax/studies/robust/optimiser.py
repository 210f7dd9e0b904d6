"""SLSQP on the sample-average problem, and the best iterate it saw."""

from __future__ import annotations

import numpy as np

from .problem import Problem

# SLSQP's stop: the scaled objective's change between iterates (its first step moves it by
# ~FIRST_STEP²): a tail statistic of common members is not smoother than that, so tighter
# only adds iterations; a target's squared distance goes to 0, 1e-8 at a miss of 1e-4.
FTOL = {"minimize": 1e-7, "target": 1e-12}


def optimise(problem: Problem) -> tuple[np.ndarray, list[dict], str]:
    """SLSQP from the start; returns (best x, the iterates, SciPy's message)."""
    from scipy.optimize import minimize

    config = problem.config
    x0 = np.array([v.to_unit(v.start) for v in config.variables])
    iterates: list[dict] = []

    def record(x):
        out = problem.evaluate(x)
        iterates.append(_iterate_entry(problem, out))

    record(x0)
    def margin(x, j):
        return problem.evaluate(x)["probabilities"][j] - config.constraints[j].probability

    constraints = [{"type": "ineq", "fun": margin, "args": (j,),
                    "jac": lambda x, j: problem.evaluate(x)["dp_dx"][j]}
                   for j in range(len(config.constraints))]  # fmt: skip
    result = minimize(lambda x: problem.evaluate(x)["f"], x0,
                      jac=lambda x: problem.evaluate(x)["df_dx"], method="SLSQP",
                      bounds=[(0.0, 1.0)] * len(x0), constraints=constraints, callback=record,
                      options={"maxiter": config.max_iterations,
                               "ftol": FTOL[config.objective.sense]})  # fmt: skip
    # The best iterate seen: feasible first (smoothed constraints), then the objective.
    candidates = list(problem.cache.items())
    feasible = [(k, o) for k, o in candidates if problem.feasible(o)]
    pool = feasible or candidates
    key = min(pool, key=lambda ko: ko[1]["f"] if feasible else -problem.feasibility(ko[1]))[0]
    best = np.array(key)
    if not np.allclose(best, result.x):
        record(best)
    return best, iterates, str(result.message)


def _iterate_entry(problem: Problem, out: dict) -> dict:
    return {"design": out["design"], "objective": out["statistic"],
            "constraints": [{"metric": c.metric, "probability_smoothed": p,
                             "probability": e}
                            for c, p, e in zip(problem.config.constraints,
                                               out["probabilities"], out["exact_probabilities"],
                                               strict=True)]}  # fmt: skip
