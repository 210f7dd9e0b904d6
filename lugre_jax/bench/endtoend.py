"""End to end, as a user waits: whole processes from start to exit, side by side.

`lugre-jax sweep CONFIG --out DIR` (plots on, as a user runs it) against the CVODES peer
`python -m lugre_jax.peers.cvodes_sweep CONFIG --out DIR --processes 2` (a plain script
on 2 processes, writing its table too), on the same config, so on the same members;
alternating, with the compiled solves warm (the project's persistent cache). Plain
sweeps and sensitivity sweeps (d v_plateau / d(m, C, E, σ0): CVODES forward sensitivities
for the peer). Then the project on 1 worker against 2, on the same members.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from .members import WRT, alternate, write_config

SIZES = (1000, 5000, 10_000)
SENSITIVITY_SIZES = (1000, 2000, 5000, 10_000)
QUICK_SIZES = (64,)
ROUNDS = 3
CORES_MEMBERS = 5000


def _timed(command: list[str]) -> float:
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr[-2000:]}")
    return seconds


def _ours(config: Path, root: Path, *flags: str):
    out = Path(tempfile.mkdtemp(dir=root)) / "sweep"
    seconds = _timed([sys.executable, "-m", "lugre_jax.cli", "sweep", str(config), "--out",
                      str(out), "--no-progress", *flags])  # fmt: skip
    return seconds, json.loads((out / "run.json").read_text()), out


def _peer(config: Path, root: Path, rtol: float, sensitivity: bool):
    out = Path(tempfile.mkdtemp(dir=root)) / "peer"
    command = [sys.executable, "-m", "lugre_jax.peers.cvodes_sweep", str(config), "--out",
               str(out), "--processes", "2", "--rtol", repr(rtol), "--atol", repr(rtol)]
    return _timed(command + (["--sensitivity"] if sensitivity else [])), out


def _summary(runs: list) -> dict:
    walls = [wall for wall, _, _ in runs]
    seconds = [run["seconds"] for _, run, _ in runs]
    outside = [s["total"] - s["solve"] for s in seconds]
    return {"seconds": float(np.median(walls)), "walls": walls,
            "solve_s": float(np.median([s["solve"] for s in seconds])),
            "outside_solve_s": float(np.median(outside)),
            "parts_s": {k: float(np.median([s[k] for s in seconds])) for k in seconds[0]},
            "lockstep": float(np.median([run["lockstep"] for _, run, _ in runs]))}  # fmt: skip


def _agreement(ours: Path, peer: Path) -> dict:
    """The two tables side by side: v_plateau, and the elasticities where there are any."""
    import pandas as pd

    a = pd.read_parquet(ours / "results.parquet")
    b = pd.read_parquet(peer / "results.parquet")
    ok = (a["status"] == "ok") & (b["status"] == "ok")
    out = {"v_plateau_max_rel": float((a.loc[ok, "v_plateau"] / b.loc[ok, "v_plateau"] - 1)
                                      .abs().max())}  # fmt: skip
    names = [f"d_v_plateau_d_{p}" for p in WRT]
    if all(n in a and n in b for n in names):
        out["elasticity_max_abs_diff"] = float(max(
            ((a.loc[ok, n] - b.loc[ok, n]) * a.loc[ok, p] / a.loc[ok, "v_plateau"]).abs().max()
            for n, p in zip(names, WRT, strict=True)))  # fmt: skip
    return out


def endtoend_rows(quick: bool, peer_rtol: float = 1e-7) -> dict:
    rounds = 1 if quick else ROUNDS
    out = {"peer_rtol": peer_rtol, "plain": [], "sensitivity": []}
    with tempfile.TemporaryDirectory(prefix="lugre-bench-") as tmp:
        root = Path(tmp)
        for sensitivity in (False, True):
            sizes = QUICK_SIZES if quick else (SENSITIVITY_SIZES if sensitivity else SIZES)
            for n in sizes:
                config = write_config(root, n, sensitivity=sensitivity)
                if not quick:
                    _ours(config, root)  # warm: the compiled solves are in the cache
                ours, peer = alternate(
                    [lambda c=config: _ours(c, root),
                     lambda c=config, s=sensitivity: _peer(c, root, peer_rtol, s)], rounds)
                ratios = [p / o for (o, _, _), (p, _) in zip(ours, peer, strict=True)]
                row = {"members": n, "lugre_jax": _summary(ours),
                       "cvodes_2_processes": {"seconds": float(np.median([p for p, _ in peer])),
                                              "walls": [p for p, _ in peer]},
                       "ratio": float(np.median(ratios)), "ratios": ratios,
                       "agreement": _agreement(ours[-1][2], peer[-1][1])}  # fmt: skip
                out["sensitivity" if sensitivity else "plain"].append(row)
                print(json.dumps(row), flush=True)
        if not quick:  # a smoke test has no use for it
            out["cores"] = _cores(root, CORES_MEMBERS, rounds)
    return out


def _cores(root: Path, n: int, rounds: int) -> dict:
    """The project on 1 worker against 2, the same members: solve seconds and how evenly
    the 2 workers finish (their last rows' times, against a segment's median time)."""
    config = write_config(root, n)
    _ours(config, root, "--no-plots", "--workers", "2")
    one, two = alternate([lambda: _ours(config, root, "--no-plots", "--workers", "1"),
                          lambda: _ours(config, root, "--no-plots", "--workers", "2")],
                         rounds)  # fmt: skip
    spreads = []
    for _, run, _ in two:
        last = [w["last_result_s"] for w in run["executor"]["per_worker"].values()]
        spreads.append(max(last) - min(last))
    out = {"members": n, "one_worker_solve_s": float(np.median([r["solve_seconds"]
                                                                for _, r, _ in one])),
           "two_workers_solve_s": float(np.median([r["solve_seconds"] for _, r, _ in two])),
           "finish_spread_s": float(np.median(spreads)),
           "segment_s_median": float(np.median([r["segment_seconds_median"]
                                                for _, r, _ in two]))}  # fmt: skip
    out["scaling"] = out["one_worker_solve_s"] / out["two_workers_solve_s"]
    print(json.dumps({"cores": out}), flush=True)
    return out
