"""Solver rows: the engine and its variants against every peer, on the same members.

All in this process (one core), except CVODES on 2 processes. Accuracy is v(t1) against
CVODES at rtol = atol = 1e-11 (the tight reference) and against the exact steady state.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from .members import T1, alternate, four_param_members, median_time, sweep_config

SENSITIVITY = (("v_plateau", "v_peak"), ("m", "C", "E", "sigma0"))
ERROR_TARGET = 1e-5  # worst v(t1) error against the tight reference, issue 5
SIDE_BY_SIDE_ROUNDS = 7


def engine(members, settings, chunk_size, order, sensitivity=None):
    """The sweep engine's solve path in this process: cost-ordered, padded chunks, then
    the retry pass (members that ran out of steps, in chunks of 16 with the retry budget).

    Returns a function of no arguments → (v_plateau, lockstep factor).
    """
    import pandas as pd

    from ..model.params import Params
    from ..solver.status import Status
    from ..sweep.chunks import plan
    from ..sweep.engine import RETRY_CHUNK_SIZE

    n = len(next(iter(members.values())))
    table = pd.DataFrame(members)
    table.insert(0, "member", np.arange(n))
    chunks = plan(table, Params(), chunk_size, order=order)
    retry_settings = dataclasses.replace(
        settings, max_steps=sweep_config(n).execution.retry_max_steps
    )

    def solve(chunk_list, solver_settings, size, v, steps):
        from ..solver.batch import batch_solver, stack

        numbers = solver_settings.numbers()
        solver = batch_solver(solver_settings.structure(), size, numbers, sensitivity)
        lock, stuck = 0.0, []
        for c in chunk_list:
            k = len(c.members)
            values = {a: np.concatenate([x, np.repeat(x[-1:], size - k)])
                      for a, x in c.values.items()}  # fmt: skip
            out = solver(stack(values).as_dict(), numbers)
            v[c.members] = np.asarray(out["v_plateau"])[:k]
            steps[c.members] = np.asarray(out["num_steps"])[:k]
            lock += float(np.max(np.asarray(out["num_steps"]))) * size
            stuck += list(c.members[np.asarray(out["status"])[:k] == Status.MAX_STEPS])
        return lock, stuck

    def run():
        v, steps = np.empty(n), np.empty(n)
        lock, stuck = solve(chunks, settings, chunk_size, v, steps)
        if stuck:
            retry = plan(table.iloc[stuck].reset_index(drop=True), Params(), RETRY_CHUNK_SIZE,
                         order="none", prefix="retry")  # fmt: skip
            lock += solve(retry, retry_settings, RETRY_CHUNK_SIZE, v, steps)[0]
        return v, lock / steps.sum()

    return run


def solver_rows(quick: bool) -> tuple[list[dict], dict | None, dict]:
    """(rows, sensitivity cost, side by side) for `quick` (32 members, 1 repeat) or the
    full 1024."""
    import jax
    from jax import lax

    from ..model.params import Params
    from ..model.reference import solve_reference
    from ..model.steady import steady_state
    from ..peers import cvodes
    from ..solver.batch import run_batch, stack
    from ..solver.member import run_member

    n = 32 if quick else 1024
    n_scipy = 2 if quick else 32
    repeats = 1 if quick else 3
    chunk = 16 if quick else 256
    members = four_param_members(n)
    params = stack(members)
    reference = cvodes.solve_members(members, t1=T1, rtol=1e-11, atol=1e-11)["v_end"]
    exact = np.asarray(jax.vmap(lambda p: steady_state(p).v)(params))
    rows = []

    def record(name, group, count, seconds, v, **extra):
        idx = slice(0, count)
        err = np.abs(np.asarray(v) / reference[idx] - 1)
        row = {"name": name, "group": group, "members": count, "seconds": seconds,
               "members_per_s": count / seconds,
               "err_vs_reference_max": float(np.max(err)),
               "err_vs_steady_max": float(np.max(np.abs(np.asarray(v) / exact[idx] - 1))),
               **extra}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)

    default = sweep_config(n).simulation  # FusedKvaerno3, rtol = atol = 1e-6, n_save = 0...
    name = f"lugre-jax engine {default.solver} rtol=1e-6"  # the variants below
    solvers = (default.solver, "Kvaerno3", "Kvaerno4", "Kvaerno5")
    variants = [(default.solver, default.rtol)] if quick else [
        (s, tol) for s in solvers for tol in (1e-5, 1e-6, 1e-7)
    ]  # fmt: skip
    for solver, tol in variants:
        settings = dataclasses.replace(default, solver=solver, rtol=tol, atol=tol)
        seconds, (v, lock) = median_time(engine(members, settings, chunk, "cost"), repeats)
        is_default = settings == default
        record(f"lugre-jax engine {solver} rtol={tol:g}", solver, n, seconds, v,
               lockstep=lock, chunk=chunk, default=is_default)  # fmt: skip
    default_run = engine(members, default, chunk, "cost")  # compiled for its row above
    seconds, (v, lock) = median_time(engine(members, default, chunk, "none"), repeats)
    record(f"{name}, no ordering", "ordering off", n, seconds, v, lockstep=lock,
           chunk=chunk)  # fmt: skip
    # `--quick` is a smoke test of the peers: the engine's other variants (each its own
    # compile, ~10 s) and the sensitivity solve (tested in test_linsolve.py and
    # test_sensitivity_sweep.py) are left to the full run.
    sensitivity = None
    if not quick:
        for linear in ("small", "lu"):
            settings = dataclasses.replace(default, linear_solver=linear)
            seconds, (v, lock) = median_time(engine(members, settings, chunk, "cost"), repeats)
            record(f"{name}, linear solver '{linear}'",
                   "linear solver", n, seconds, v, lockstep=lock, chunk=chunk)  # fmt: skip

        # The sensitivity sweep's solve (plain metrics + d/d(m, C, E, sigma0) of v_plateau
        # and v_peak by forward mode) against the plain one, same members and chunks.
        # In alternating rounds, as the peers below: the ratio is the median of the rounds'.
        sens_run = engine(members, default, chunk, "cost", SENSITIVITY)
        sens_run()  # its compile
        rounds = side_by_side(default_run, {"sensitivity": sens_run}, SIDE_BY_SIDE_ROUNDS,
                              label="sensitivity rounds")  # fmt: skip
        sensitivity = {"members": n, "plain_s": float(np.median(rounds["seconds"]["engine"])),
                       "sensitivity_s": float(np.median(rounds["seconds"]["sensitivity"])),
                       "ratio": rounds["speedup_median"]["sensitivity"],
                       "ratios": rounds["speedup"]["sensitivity"], "metrics": SENSITIVITY[0],
                       "wrt": SENSITIVITY[1]}  # fmt: skip
        print(json.dumps({"sensitivity": sensitivity}), flush=True)

    # diffrax as it comes: Kvaerno5, lineax LU, I-control (which needs more steps than the
    # sweep's first-pass budget for some members).
    naive = dataclasses.replace(default, solver="Kvaerno5", linear_solver="lu", pcoeff=0.0,
                                icoeff=1.0, max_steps=8192)  # fmt: skip
    seconds, out = median_time(lambda: jax.block_until_ready(run_batch(params, naive)), repeats)
    record("naive jit(vmap(diffeqsolve)) Kvaerno5 rtol=1e-6", "naive", n, seconds,
           out["v_plateau"])  # fmt: skip
    loop = jax.jit(lambda p: lax.map(lambda q: run_member(q, default)["v_plateau"], p))
    seconds, v = median_time(lambda: jax.block_until_ready(loop(params)), repeats)
    record(f"jitted loop over members (lax.map) {default.solver} rtol=1e-6", "loop", n,
           seconds, v)  # fmt: skip

    sub = {k: x[:n_scipy] for k, x in members.items()}
    for method in ("Radau", "BDF", "LSODA"):

        def scipy_run(method=method):
            return np.array([solve_reference(Params(**{k: x[i] for k, x in sub.items()}), T1,
                                             method=method, rtol=1e-6, atol=1e-6).y[1, -1]
                             for i in range(n_scipy)])  # fmt: skip

        seconds, v = median_time(scipy_run, repeats)
        record(f"SciPy solve_ivp {method} rtol=1e-6", f"scipy {method}", n_scipy, seconds, v)
    for tol in (1e-7,) if quick else (1e-6, 1e-7, 1e-8):
        seconds, out = median_time(
            lambda tol=tol: cvodes.solve_members(members, t1=T1, rtol=tol, atol=tol), repeats
        )
        record(f"CVODES (CasADi) rtol={tol:g}, serial", "CVODES serial", n, seconds,
               out["v_end"], rtol=tol)  # fmt: skip
    # The peer for the side-by-side rounds: the fastest serial CVODES within 1e-5.
    within = [r for r in rows if r["group"] == "CVODES serial"
              and r["err_vs_reference_max"] <= ERROR_TARGET] or [rows[-1]]  # fmt: skip
    peer_tol = max(within, key=lambda r: r["members_per_s"])["rtol"]
    peers = {f"CVODES rtol={peer_tol:g}, serial": lambda: cvodes.solve_members(
        members, t1=T1, rtol=peer_tol, atol=peer_tol)}  # fmt: skip
    pool = None if quick else cvodes.worker_pool(2)
    try:
        if pool is not None:
            for tol in (1e-6, 1e-7, 1e-8):
                seconds, out = median_time(lambda tol=tol: cvodes.solve_members_parallel(
                    members, t1=T1, rtol=tol, atol=tol, pool=pool), repeats)  # fmt: skip
                record(f"CVODES (CasADi) rtol={tol:g}, 2 processes", "CVODES 2 processes", n,
                       seconds, out["v_end"], rtol=tol)  # fmt: skip
            peers[f"CVODES rtol={peer_tol:g}, 2 processes"] = (
                lambda: cvodes.solve_members_parallel(members, t1=T1, rtol=peer_tol,
                                                      atol=peer_tol, pool=pool))  # fmt: skip
        side = side_by_side(default_run, peers, rounds=1 if quick else SIDE_BY_SIDE_ROUNDS)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    return rows, sensitivity, side


def side_by_side(engine_run, peers: dict, rounds: int, label: str = "side_by_side") -> dict:
    """The engine at the defaults and each peer in alternating rounds (engine, peers...):
    a change of the machine's load between rounds then weighs on all of them. Per round,
    the peer's time ÷ the engine's (the engine's speed-up); their median and range."""
    names, fns = ["engine", *peers], [engine_run, *peers.values()]
    timed = [lambda fn=fn: median_time(fn, 1, warmup=False)[0] for fn in fns]
    times = dict(zip(names, alternate(timed, rounds), strict=True))
    speedups = {name: [p / e for p, e in zip(times[name], times["engine"], strict=True)]
                for name in peers}  # fmt: skip
    out = {"rounds": rounds, "seconds": times, "speedup": speedups,
           "speedup_median": {k: float(np.median(v)) for k, v in speedups.items()}}  # fmt: skip
    print(json.dumps({label: out}), flush=True)
    return out
