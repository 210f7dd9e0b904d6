"""A Bayesian calibration run: the chains sampled, then design.json, posterior.nc and
report/ written (`design.run_design` dispatches `kind = "bayes"` here)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any

from .chains import sample
from .config import BayesConfig
from .model import Solves
from .report import convergence_problems, inference_data, predictive, summarize, units, write_report


def run(config: BayesConfig, out_dir: str | Path, solves: Solves | None = None) -> dict[str, Any]:
    """Sample the posterior; write design.json, posterior.nc and report/; return the
    summary (also `design.json`'s content). `solves`: one already compiled for `config`."""
    start = time.perf_counter()
    samples = sample(config, solves)
    idata = inference_data(config, samples)
    summary = summarize(config, samples, idata)
    posterior = summary["posterior"]
    problems = convergence_problems(config, summary)
    result = {
        "kind": "bayes",
        "config_path": config.path,
        "data": config.data_source,
        "fitted": {name: posterior[name]["q50"] for name in config.inferred},
        "status": "not_converged" if problems else "ok",
        "problems": problems,
        "iterations": config.warmup + config.draws,
        "chains": config.chains,
        "warmup": config.warmup,
        "draws": config.draws,
        **summary,
        "step_size": [float(s) for s in samples["step_size"]],
        "mean_tree_depth": float(samples["tree_depth"].mean()),
        "max_tree_depth_hits": int((samples["tree_depth"] >= config.max_tree_depth).sum()),
        "gradient_evaluations": samples["gradient_evaluations"],
        "member_solves": samples["member_solves"],
        "compile_seconds": samples["compile_seconds"],
        "sampling_seconds": samples["sampling_seconds"],
        "solve_seconds": samples["solve_seconds"],
        # Processes the chains ran on (0: this one), and their whole part of the wall.
        "workers": samples["workers"],
        "processes_seconds": samples.get("processes_seconds"),
        "observed_columns": list(config.observations.columns),
        "units": units(config),  # of the posterior's quantities (SI, as every value here)
        "noise": {c: {k: v, **({"group": config.noise_groups[c]} if c in config.noise_groups
                               else {})} for c, (k, v) in config.noise.items()},  # fmt: skip
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    idata.to_netcdf(str(out / "posterior.nc"))
    bands = predictive(config, samples)
    result["wall_seconds"] = time.perf_counter() - start
    write_report(config, result, samples, bands, out / "report")
    result["wall_seconds"] = time.perf_counter() - start
    (out / "design.json").write_text(json.dumps(result, indent=2) + "\n")
    for problem in problems:
        print(f"bayes: not converged: {problem}", file=sys.stderr)
    return result
