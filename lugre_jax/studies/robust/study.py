"""A robust design run: optimised on the common members, validated on new ones, then
design.json and report/ written (`design.run_design` dispatches `kind = "robust"` here)."""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

from ...sweep.uncertainty import json_safe
from .config import RobustConfig
from .optimiser import optimise
from .problem import Problem
from .report import summarize, write_report
from .sample import Sample, spec_of


def run(config: RobustConfig, out_dir: str | Path) -> dict[str, Any]:
    """Optimise, validate, and write DIR/design.json and DIR/report/; return the result."""
    from ...sweep.engine import make_executor

    started = time.perf_counter()
    workers = config.uncertainty.execution.workers
    executor = make_executor(workers, spec=spec_of(config, config.uncertainty))
    try:
        sample = Sample(config, config.uncertainty, executor, workers)
        problem = Problem(config, sample)
        best_x, iterates, message = optimise(problem)
        best = problem.evaluate(best_x)
        validation_config = dataclasses.replace(config.uncertainty, n=config.validation_members,
                                                seed=config.seed + 1)  # fmt: skip
        validation = Sample(config, validation_config, executor, workers)
        held_out = validation.solve(best["design"])
    except BaseException:  # Ctrl-C or a failure: the workers are stopped, not waited for
        executor.terminate()
        raise
    finally:
        executor.close()
    result = summarize(config, problem, best, iterates, message, held_out,
                     sample.solved + validation.solved, time.perf_counter() - started)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "design.json").write_text(json.dumps(json_safe(result), indent=2) + "\n")
    write_report(config, result, problem.evaluations[0]["columns"], held_out, out / "report")
    return result
