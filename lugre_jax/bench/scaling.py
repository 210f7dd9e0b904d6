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

from .members import RANGES, T1, sweep_config

SIZES = (100, 300, 1000, 3000, 10_000)
QUICK_SIZES = (16,)
SETUPS = ((1, 256), (2, 128), (2, 256), (2, 512))  # (workers, chunk size) at 4096 members


def _sweep_once(config, root: Path) -> tuple[float, object]:
    from ..sweep import run_sweep

    out = Path(tempfile.mkdtemp(dir=root))
    start = time.perf_counter()
    result = run_sweep(config, out / "sweep", progress=False, plots=False)
    return time.perf_counter() - start, result


def _sweep_rate(n: int, workers: int, chunk: int, repeats: int, root: Path, exact,
                warmup: bool = True) -> dict:  # fmt: skip
    config = sweep_config(n, "lhs", workers=workers, chunk_size=chunk)
    if warmup:  # a sweep with the same chunk shape, so every timed run is warm
        warm = min(n, 2 * chunk)
        _sweep_once(sweep_config(warm, "lhs", workers=workers, chunk_size=chunk), root)
    walls, inside = [], []
    for _ in range(repeats):
        wall, result = _sweep_once(config, root)
        walls.append(wall)
        inside.append(result.run["chunk_seconds_sum"] / workers)
    table = result.table
    v = table["v_plateau"].to_numpy()
    members = {k: table[k].to_numpy() for k in RANGES}
    return {"members": n, "workers": workers, "chunk": chunk,
            "seconds": float(np.median(walls)), "members_per_s": n / float(np.median(walls)),
            "members_per_s_in_chunks": n / float(np.median(inside)),
            "ok": int((table["status"] == "ok").sum()),
            "err_vs_steady_max": float(np.nanmax(np.abs(v / exact(members) - 1)))}  # fmt: skip


def _cvodes_rate(n: int, repeats: int, exact) -> dict:
    from ..peers import cvodes
    from ..sweep.sampling import members as sample

    table = sample(sweep_config(n, "lhs"))
    members = {k: table[k].to_numpy() for k in RANGES}
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()  # its own pool start-up included, as a script would
        out = cvodes.solve_members_parallel(members, t1=T1, rtol=1e-7, atol=1e-7, processes=2)
        walls.append(time.perf_counter() - start)
    v = out["v_end"]
    return {"members": n, "workers": 2, "seconds": float(np.median(walls)),
            "members_per_s": n / float(np.median(walls)), "ok": int(out["ok"].sum()),
            "err_vs_steady_max": float(np.nanmax(np.abs(v / exact(members) - 1)))}  # fmt: skip


def scaling_rows(quick: bool) -> dict:
    import jax

    from ..batch import stack
    from ..steady import steady_state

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
            engine = _sweep_rate(n, 2, 256, repeats, root, exact, warmup=not quick)
            peer = _cvodes_rate(n, repeats, exact)
            row = {"members": n, "engine": engine, "cvodes_2_processes": peer,
                   "ratio": engine["members_per_s"] / peer["members_per_s"]}  # fmt: skip
            out["vs_members"].append(row)
            print(json.dumps(row), flush=True)
        for workers, chunk in setups:
            row = _sweep_rate(setup_members, workers, chunk, repeats, root, exact, not quick)
            out["setups"].append(row)
            print(json.dumps(row), flush=True)
    return out
