"""Start-up costs, each in a fresh process: compiling the batch solve cold (empty caches)
and warm (persistent compilation cache + exported trace), and a one-member
`lugre-jax simulate` from process start to its printed result."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

# Times the stages of a worker's first chunk: imports (and the members), tracing (or
# loading the exported trace), the first call (XLA compile or cache load, then the solve)
# and a second call.
_CHILD = r"""
import json, time
t0 = time.perf_counter()
from lugre_jax import runtime
runtime.configure()
import jax
from lugre_jax.solver.batch import stack
from lugre_jax.bench.members import four_param_members, sweep_config
from lugre_jax.solver.compiled import batch_solver
settings, size = sweep_config({size}).simulation, {size}
batch = stack(four_param_members(size)).as_dict()
t_import = time.perf_counter()
solver = batch_solver(settings, size)
t_trace = time.perf_counter()
jax.block_until_ready(solver(batch))
t_first = time.perf_counter()
jax.block_until_ready(solver(batch))
t_second = time.perf_counter()
print(json.dumps({{"import_s": t_import - t0, "trace_or_load_s": t_trace - t_import,
                   "first_call_s": t_first - t_trace, "solve_s": t_second - t_first}}))
"""


def _env(cache: str) -> dict:
    # As a sweep worker runs: one XLA thread, equinox's checks as NaN (exportable traces).
    from ..sweep.executors import worker_environment

    return dict(os.environ, LUGRE_JAX_CACHE=cache, **worker_environment())


def _batch_compile(cache: str, size: int) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD.format(size=size)], env=_env(cache),
                         check=True, capture_output=True, text=True)  # fmt: skip
    row = json.loads(out.stdout.strip().splitlines()[-1])
    # Compile time: everything before the first result, less the imports and the solve.
    row["compile_s"] = row["trace_or_load_s"] + row["first_call_s"] - row["solve_s"]
    row["to_first_result_s"] = row["import_s"] + row["trace_or_load_s"] + row["first_call_s"]
    return row


def _simulate_process(cache: str) -> float:
    env = dict(os.environ, LUGRE_JAX_CACHE=cache)
    env.pop("EQX_ON_ERROR", None)  # the CLI chooses
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "lugre_jax.cli", "simulate", "--json"], env=env,
                   check=True, capture_output=True)  # fmt: skip
    return time.perf_counter() - start


def startup_rows(quick: bool) -> dict:
    size = 16 if quick else 256
    repeats = 1 if quick else 3
    cold_batch, warm_batch, cold_sim, warm_sim = [], [], [], []
    for _ in range(1 if quick else 2):
        with tempfile.TemporaryDirectory(prefix="lugre-cache-") as cache:
            cold_batch.append(_batch_compile(cache, size))
            warm_batch += [_batch_compile(cache, size) for _ in range(repeats)]
            cold_sim.append(_simulate_process(cache))
            warm_sim += [_simulate_process(cache) for _ in range(repeats)]

    def median(rows):
        return {k: float(np.median([r[k] for r in rows])) for k in rows[0]}

    out = {"chunk_size": size, "batch_cold": median(cold_batch), "batch_warm": median(warm_batch),
           "simulate_cli_cold_s": float(np.median(cold_sim)),
           "simulate_cli_warm_s": float(np.median(warm_sim))}  # fmt: skip
    print(json.dumps(out), flush=True)
    return out
