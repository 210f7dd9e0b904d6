"""End to end through `run_sweep`: throughput against the number of members, 1 vs 2
workers and chunk sizes, against CVODES on 2 processes that it starts itself.

Each project run is a real sweep into a fresh directory (members → chunks → spawned
workers → parquet), timed from the call to its return with a warm compilation cache: the
workers' start-up (spawn, imports, loading the exported solve) is included, as it is for a
user. CVODES gets the same members and starts its own pool of 2 processes each time.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .members import RANGES, T1, alternate, sweep_config

SIZES = (100, 300, 1000, 3000, 10_000)
QUICK_SIZES = (16,)
SETUPS = ((1, 256), (2, 128), (2, 256), (2, 512))  # (workers, chunk size) at 4096 members


def _sweep_once(config, root: Path) -> tuple[float, object]:
    from ..sweep import run_sweep

    out = Path(tempfile.mkdtemp(dir=root))
    start = time.perf_counter()
    result = run_sweep(config, out / "sweep", progress=False, plots=False)
    return time.perf_counter() - start, result


def _engine_summary(n, workers, chunk, runs, exact) -> dict:
    walls = [wall for wall, _ in runs]
    inside = [result.run["chunk_seconds_sum"] / workers for _, result in runs]
    table = runs[-1][1].table
    v = table["v_plateau"].to_numpy()
    members = {k: table[k].to_numpy() for k in RANGES}
    return {"members": n, "workers": workers, "chunk": chunk,
            "seconds": float(np.median(walls)), "members_per_s": n / float(np.median(walls)),
            "members_per_s_in_chunks": n / float(np.median(inside)),
            "ok": int((table["status"] == "ok").sum()),
            "err_vs_steady_max": float(np.nanmax(np.abs(v / exact(members) - 1)))}  # fmt: skip


def _engine_runs(n, workers, chunk, root, warmup=True):
    """A function of no arguments → one timed sweep (after an optional warm-up sweep with
    the same chunk shape, so that every timed run is warm)."""
    config = sweep_config(n, "lhs", workers=workers, chunk_size=chunk)
    if warmup:
        _sweep_once(sweep_config(min(n, 2 * chunk), "lhs", workers=workers, chunk_size=chunk),
                    root)  # fmt: skip
    return lambda: _sweep_once(config, root)


def _cvodes_members(n: int) -> dict:
    from ..sweep.sampling import members as sample

    table = sample(sweep_config(n, "lhs"))
    return {k: table[k].to_numpy() for k in RANGES}


def _cvodes_once(members) -> tuple[float, dict]:
    from ..peers import cvodes

    start = time.perf_counter()  # its own pool start-up included, as a script would
    out = cvodes.solve_members_parallel(members, t1=T1, rtol=1e-7, atol=1e-7, processes=2)
    return time.perf_counter() - start, out


def _cvodes_summary(members, runs, exact) -> dict:
    n = len(next(iter(members.values())))
    walls = [wall for wall, _ in runs]
    out = runs[-1][1]
    v = out["v_end"]
    return {"members": n, "workers": 2, "seconds": float(np.median(walls)),
            "members_per_s": n / float(np.median(walls)), "ok": int(out["ok"].sum()),
            "err_vs_steady_max": float(np.nanmax(np.abs(v / exact(members) - 1)))}  # fmt: skip


def scaling_rows(quick: bool) -> dict:
    import jax

    from ..model.steady import steady_state
    from ..solver.batch import stack

    solve_exact = jax.jit(jax.vmap(lambda p: steady_state(p).v))

    def exact(members):
        return np.asarray(solve_exact(stack(members)))

    repeats = 1 if quick else 3
    sizes = QUICK_SIZES if quick else SIZES
    setups = ((1, 16),) if quick else SETUPS
    setup_members = 64 if quick else 4096
    out = {"vs_members": [], "setups": []}
    with tempfile.TemporaryDirectory(prefix="lugre-bench-") as tmp:
        root = Path(tmp)
        for n in sizes:
            # Alternating, engine then CVODES, so that a change of the machine's load
            # between repeats weighs on both; the ratio is the median of the rounds'.
            engine_once = _engine_runs(n, 2, 256, root, warmup=not quick)
            peer_members = _cvodes_members(n)
            engine_runs, peer_runs = alternate(
                [engine_once, lambda m=peer_members: _cvodes_once(m)], repeats)  # fmt: skip
            engine = _engine_summary(n, 2, 256, engine_runs, exact)
            peer = _cvodes_summary(peer_members, peer_runs, exact)
            ratios = [p / e for (e, _), (p, _) in zip(engine_runs, peer_runs, strict=True)]
            row = {"members": n, "engine": engine, "cvodes_2_processes": peer,
                   "ratio": float(np.median(ratios)), "ratios": ratios}  # fmt: skip
            out["vs_members"].append(row)
            print(json.dumps(row), flush=True)
        # The setups against each other, in alternating rounds too.
        onces = [_engine_runs(setup_members, w, c, root, not quick) for w, c in setups]
        runs = alternate(onces, repeats)
        for (workers, chunk), done in zip(setups, runs, strict=True):
            row = _engine_summary(setup_members, workers, chunk, done, exact)
            out["setups"].append(row)
            print(json.dumps(row), flush=True)
    return out
