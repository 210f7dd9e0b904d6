"""Start-up, as a user waits for it: whole `lugre-jax` processes from start to exit.

In a fresh, empty cache directory (`LUGRE_JAX_CACHE`) per round:

- a small sweep cold (nothing compiled yet), then warm, then after changing each numeric
  setting (t1, the tolerances, dt_max, a gate's position) to a value this cache has never
  seen: with the numeric settings traced, that is a warm run too; plain and sensitivity;
- `simulate --json` cold, warm, and with an end time it has never seen;
- `steady --json`, `--help` and `sweep --help`.

Cold minus warm is the compile (and trace/export) a first run pays.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .members import T1, write_config

MEMBERS = 300
# Each value is new to the round's cache; the warm run's are t1 = 1.5, rtol = atol = 1e-6.
WHAT_IFS = {"t1=1.4": {"t1": 1.4}, "t1=1.3": {"t1": 1.3}, "rtol=atol=2e-6": {"rtol": 2e-6,
            "atol": 2e-6}, "dt_max=0.05": {"dt_max": 0.05}}  # fmt: skip
# The default gate is (0.05, 0.11): the same count (the structure), new positions.
WHAT_IFS.update({"gates=[[0.04,0.1]]": {"gates": [[0.04, 0.1]]},
                 "gates=[[0.06,0.12]]": {"gates": [[0.06, 0.12]]}})  # fmt: skip
SIMULATE_T1 = (2.1, 2.3, 2.7)


def _seconds(args: list[str], cache: str) -> float:
    env = dict(os.environ, LUGRE_JAX_CACHE=cache)
    start = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "lugre_jax.cli", *args], env=env,
                          capture_output=True, text=True)  # fmt: skip
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"lugre-jax {' '.join(args)} failed: {done.stderr[-2000:]}")
    return seconds


def _sweep(config: Path, cache: str, out: Path) -> float:
    return _seconds(["sweep", str(config), "--out", str(out), "--no-progress", "--no-plots"],
                    cache)  # fmt: skip


def _sweeps(root: Path, cache: str, n: int, sensitivity: bool, repeats: int) -> dict:
    kind = "sensitivity" if sensitivity else "plain"
    outs = iter(root / f"{kind}-out-{i}" for i in range(10_000))
    base = write_config(root, n, f"{kind}-base", sensitivity=sensitivity)
    cold = _sweep(base, cache, next(outs))
    warm_before = [_sweep(base, cache, next(outs)) for _ in range(repeats)]
    # One run of each what-if (its value is then no longer new), between warm runs.
    seconds = {}
    for i, (label, values) in enumerate(WHAT_IFS.items()):
        values = dict(values)
        t1 = values.pop("t1", T1)
        config = write_config(root, n, f"{kind}-{i}", sensitivity=sensitivity, t1=t1,
                              simulation=values)  # fmt: skip
        seconds[label] = _sweep(config, cache, next(outs))
    warm_after = [_sweep(base, cache, next(outs)) for _ in range(repeats)]
    warm = float(np.median(warm_before + warm_after))
    return {"cold_s": cold, "warm_s": warm, "warm_runs": warm_before + warm_after,
            "compile_s": cold - warm, "what_if_s": seconds,
            "what_if_ratio": {k: v / warm for k, v in seconds.items()}}  # fmt: skip


def _simulate(cache: str, repeats: int) -> dict:
    cold = _seconds(["simulate", "--json"], cache)
    warm = [_seconds(["simulate", "--json"], cache) for _ in range(repeats)]
    new_t1 = {f"t1={t1}": _seconds(["simulate", "--t1", str(t1), "--json"], cache)
              for t1 in SIMULATE_T1}  # fmt: skip
    return {"cold_s": cold, "warm_s": float(np.median(warm)), "new_t1_s": new_t1}


def startup_rows(quick: bool) -> dict:
    """Medians over rounds (2, or 1 with `quick`, which also uses 16 members)."""
    n, rounds, repeats = (16, 1, 1) if quick else (MEMBERS, 2, 2)
    runs = []
    for _ in range(rounds):
        with (tempfile.TemporaryDirectory(prefix="lugre-cache-") as cache,
              tempfile.TemporaryDirectory(prefix="lugre-startup-") as tmp):  # fmt: skip
            root = Path(tmp)
            runs.append({
                "help_s": float(np.median([_seconds(["--help"], cache) for _ in range(3)])),
                "sweep_help_s": float(np.median([_seconds(["sweep", "--help"], cache)
                                                 for _ in range(3)])),
                "steady_json_s": float(np.median([_seconds(["steady", "--json"], cache)
                                                  for _ in range(3)])),
                "simulate": _simulate(cache, repeats),
                "plain": _sweeps(root, cache, n, False, repeats),
                "sensitivity": _sweeps(root, cache, n, True, repeats),
            })  # fmt: skip
    out = {"members": n, "rounds": runs, **_median(runs)}
    print(json.dumps({"startup": {k: v for k, v in out.items() if k != "rounds"}}), flush=True)
    return out


def _median(runs: list[dict]) -> dict:
    """The rounds' median, key by key (nested dicts kept; lists of runs dropped)."""
    first = runs[0]
    out = {}
    for key, value in first.items():
        if isinstance(value, dict):
            out[key] = _median([r[key] for r in runs])
        elif isinstance(value, int | float):
            out[key] = float(np.median([r[key] for r in runs]))
    return out
