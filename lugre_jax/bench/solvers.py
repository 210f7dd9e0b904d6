"""Solver rows: one process of the engine (the continuous slot loop, plain and with
sensitivities) against every peer on the same members, the chunked `diffeqsolve` the
sweep ran before the slot loop among them (`Chunks`).

All in this process (one core), except CVODES on 2 processes. Accuracy is v(t1) against
CVODES at rtol = atol = 1e-12 (the tight reference) and against the exact steady state.

The work-precision figure (`work_precision_rows`): FusedKvaerno3/4/5 in the slot loop at
rtol = atol 1e-4 to 1e-8 and serial CVODES at 1e-5 to 1e-9, each point timed, with the
worst and median error of v(t1), and with sensitivities the worst error of the
elasticities (θ/v)·∂v/∂θ against CVODES forward sensitivities at 1e-11. The fastest
setting of each side whose worst error is within `ERROR_TARGET` is what the end-to-end
section compares (`chosen`).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from .members import T1, WRT, alternate, four_param_members, median_time, sweep_config

SENSITIVITY = (("v_plateau",), WRT)
ERROR_TARGET = 1e-5  # worst v(t1) error against the tight reference
REFERENCE_TOL = 1e-12  # CVODES's rtol = atol for the reference v(t1)
ELASTICITY_REFERENCE_TOL = 1e-11  # and for the reference elasticities
WORK_PRECISION = {"engine": ("FusedKvaerno3", "FusedKvaerno4", "FusedKvaerno5"),
                  "engine_tolerances": (1e-4, 1e-5, 1e-6, 1e-7, 1e-8),
                  "cvodes_tolerances": (1e-5, 1e-6, 1e-7, 1e-8, 1e-9)}  # fmt: skip
SIDE_BY_SIDE_ROUNDS = 7
RETRY = {"width": 16, "segment": 256, "max_steps": 50_000}  # the sweep's second pass


class Chunks:
    """The chunked path, a peer of the slot loop (no longer a sweep's engine): a segment
    cut into chunks of `spec.width` members, each solved by one `vmap`-ed `diffeqsolve`
    (`solver.batch.batch_solver`) until its slowest member ends. Opened and called as a
    `Session` is."""

    def __init__(self, spec):
        from ..solver.batch import batch_solver

        self.spec, self.numbers = spec, spec.settings.numbers()
        self.solve_fn = batch_solver(spec.settings.structure(), spec.width, self.numbers,
                                     spec.sensitivity)  # fmt: skip

    def solve(self, member: np.ndarray, values: dict):
        import jax

        from ..execution.session import Rows, full_columns

        columns, size, parts = full_columns(self.spec, values, len(member)), self.spec.width, []
        for start in range(0, len(member), size):
            rows = slice(start, start + size)
            count = len(member[rows])
            # Padded with copies of the last member: valid parameters, results dropped.
            batch = {k: np.concatenate([v[rows], np.repeat(v[rows][-1:], size - count)])
                     for k, v in columns.items()}  # fmt: skip
            out = jax.device_get(self.solve_fn(batch, self.numbers))
            part = {"member": np.asarray(member[rows], np.int64)}
            part.update({k: np.asarray(v)[:count] for k, v in out.items()
                         if not k.startswith("e_")})  # fmt: skip
            steps = np.asarray(out["num_steps"])
            parts.append(Rows(part, slot_steps=int(steps.max()) * size,
                              member_steps=int(steps[:count].sum())))  # fmt: skip
        return Rows.concatenate(parts)

    def finish(self):
        """Nothing carries over from one call to the next."""
        from ..execution.session import failed_rows

        return failed_rows(self.spec, np.zeros(0, np.int64))


def engine(members: dict, settings, batching: str = "slots", sensitivity=None, width=256,
           lanes=None):  # fmt: skip
    """The solve of a sweep's worker in this process: its session over segments of the
    cost-ordered queue, then the second pass for members out of steps (`batching`:
    "slots", or "chunks" for the `Chunks` peer, `width` members a chunk). Compiles on the
    first call. Returns a function of no arguments → (v_plateau, lockstep, rows)."""
    from ..execution.session import Rows, Session, SessionSpec
    from ..model.names import DEFAULTS
    from ..solver.status import Status
    from ..sweep import queue

    n = len(next(iter(members.values())))
    opener = Session if batching == "slots" else Chunks
    spec = SessionSpec(settings=settings, base=(), sensitivity=sensitivity, width=width)
    if lanes is not None:
        spec = dataclasses.replace(spec, lanes=lanes)
    retry = dataclasses.replace(spec, width=RETRY["width"], segment=RETRY["segment"],
                                settings=dataclasses.replace(settings,
                                                             max_steps=RETRY["max_steps"]))
    block = {"member": np.arange(n, dtype=np.int64), **members}
    sessions = {}

    def solve(spec, segments):
        session = sessions.get(spec) or sessions.setdefault(spec, opener(spec))
        parts = [session.solve(s.member, s.values) for s in segments] + [session.finish()]
        return Rows.concatenate(parts)

    def run():
        rows = solve(spec, queue.segments([block], DEFAULTS, spec.segment, total=n))
        stuck = rows.columns["member"][rows.columns["status"] == Status.MAX_STEPS]
        if len(stuck):
            mask = np.zeros(n, bool)
            mask[stuck] = True
            again = solve(retry, queue.segments([block], DEFAULTS, retry.segment,
                                                skip=~mask, order="none"))  # fmt: skip
            keep = ~np.isin(rows.columns["member"], stuck)
            rows = Rows.concatenate([Rows({k: v[keep] for k, v in rows.columns.items()},
                                          slot_steps=rows.slot_steps,
                                          member_steps=rows.member_steps), again])
        order = np.argsort(rows.columns["member"])
        columns = {k: v[order] for k, v in rows.columns.items()}
        return columns["v_plateau"], rows.slot_steps / rows.member_steps, columns

    return run


def solver_rows(quick: bool) -> dict:
    """The rows, the side-by-side rounds, the sensitivity cost and the lockstep, for
    `quick` (32 members, 1 repeat) or the full 1024 members."""
    import jax

    from ..model.params import Params
    from ..model.reference import solve_reference
    from ..model.steady import steady_state
    from ..peers import cvodes
    from ..solver.batch import run_batch, stack

    n = 32 if quick else 1024
    n_scipy = 2 if quick else 32
    repeats = 1 if quick else 3
    members = four_param_members(n)
    params = stack(members)
    reference = cvodes.solve_members(members, t1=T1, rtol=REFERENCE_TOL,
                                     atol=REFERENCE_TOL)["v_end"]  # fmt: skip
    exact = np.asarray(jax.vmap(lambda p: steady_state(p).v)(params))
    rows = []

    def record(name, group, count, seconds, v, **extra):
        err = np.abs(np.asarray(v) / reference[:count] - 1)
        row = {"name": name, "group": group, "members": count, "seconds": seconds,
               "members_per_s": count / seconds, "err_vs_reference_max": float(np.max(err)),
               "err_vs_steady_max": float(np.max(np.abs(np.asarray(v) / exact[:count] - 1))),
               **extra}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)

    default = sweep_config(n).simulation  # FusedKvaerno3, rtol = atol = 1e-6, n_save = 0...
    slots = engine(members, default)
    for tol in (1e-6,) if quick else (1e-5, 1e-6, 1e-7):
        settings = dataclasses.replace(default, rtol=tol, atol=tol)  # the same compile
        seconds, (v, lock, _) = median_time(engine(members, settings), repeats)
        record(f"lugre-jax slots {default.solver} rtol={tol:g}", "slots", n, seconds, v,
               lockstep=lock, default=settings == default)  # fmt: skip
    chunks = engine(members, default, "chunks")
    seconds, (v, lock, _) = median_time(chunks, repeats)
    record(f"lugre-jax chunks (diffeqsolve, 256 a chunk) {default.solver} rtol=1e-6", "chunks",
           n, seconds, v, lockstep=lock)  # fmt: skip
    if not quick:
        naive = dataclasses.replace(default, solver="Kvaerno5", linear_solver="lu", pcoeff=0.0,
                                    icoeff=1.0, max_steps=8192)  # fmt: skip
        seconds, out = median_time(lambda: jax.block_until_ready(run_batch(params, naive)),
                                   repeats)  # fmt: skip
        record("naive jit(vmap(diffeqsolve)) Kvaerno5 rtol=1e-6", "naive", n, seconds,
               out["v_plateau"])  # fmt: skip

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
    # The peer: the fastest serial CVODES within the error target.
    within = [r for r in rows if r["group"] == "CVODES serial"
              and r["err_vs_reference_max"] <= ERROR_TARGET] or [rows[-1]]  # fmt: skip
    peer_tol = max(within, key=lambda r: r["members_per_s"])["rtol"]
    peers = {"chunks": lambda: chunks()[0],
             f"CVODES rtol={peer_tol:g}, serial": lambda: cvodes.solve_members(
                 members, t1=T1, rtol=peer_tol, atol=peer_tol)}  # fmt: skip
    out = {"members": n, "rows": rows, "peer_rtol": peer_tol}
    out["work_precision"] = work_precision_rows(members, default, reference, peer_tol, quick,
                                                repeats)  # fmt: skip
    if quick:
        out["side_by_side"] = side_by_side(lambda: slots()[0], peers, 1)
        return out
    pool = cvodes.worker_pool(2)
    try:
        seconds, v = median_time(lambda: cvodes.solve_members_parallel(
            members, t1=T1, rtol=peer_tol, atol=peer_tol, pool=pool)["v_end"], repeats)
        record(f"CVODES (CasADi) rtol={peer_tol:g}, 2 processes", "CVODES 2 processes", n,
               seconds, v, rtol=peer_tol)  # fmt: skip
        peers[f"CVODES rtol={peer_tol:g}, 2 processes"] = lambda: cvodes.solve_members_parallel(
            members, t1=T1, rtol=peer_tol, atol=peer_tol, pool=pool)
        out["side_by_side"] = side_by_side(lambda: slots()[0], peers, SIDE_BY_SIDE_ROUNDS)
    finally:
        pool.close()
        pool.join()
    out["sensitivity"] = sensitivity_rows(members, default, slots)
    out["lockstep"] = lockstep_rows(default)
    return out


def work_precision_rows(members: dict, default, reference, peer_tol: float, quick: bool,
                        repeats: int) -> dict:  # fmt: skip
    """Each solver's time and error at each tolerance of `WORK_PRECISION` (`quick`: the
    default solver at its tolerance and CVODES at the peer's, no sensitivities): `plain`
    (worst and median relative error of v(t1) against `reference`) and `sensitivity`
    (worst absolute error of the elasticities of v(t1) to `WRT` against CVODES forward
    sensitivities at `ELASTICITY_REFERENCE_TOL`), the defaults (the engine's, and the
    peer's `peer_tol`) marked; `chosen`: the
    fastest plain setting of each side within `ERROR_TARGET`."""
    from ..peers import cvodes

    n = len(reference)
    engines = (default.solver,) if quick else WORK_PRECISION["engine"]
    engine_tols = (default.rtol,) if quick else WORK_PRECISION["engine_tolerances"]
    cvodes_tols = (peer_tol,) if quick else WORK_PRECISION["cvodes_tolerances"]
    kinds = ("plain",) if quick else ("plain", "sensitivity")
    exact = None
    if "sensitivity" in kinds:
        exact = cvodes.solve_members_sensitivity(members, WRT, t1=T1,
                                                 rtol=ELASTICITY_REFERENCE_TOL,
                                                 atol=ELASTICITY_REFERENCE_TOL)  # fmt: skip
        exact = exact["d_v_end"] * np.stack([members[p] for p in WRT], axis=1) / exact[
            "v_end"][:, None]  # fmt: skip

    def errors(v, elasticity=None) -> dict:
        err = np.abs(np.asarray(v) / reference - 1)
        out = {"err_max": float(np.max(err)), "err_median": float(np.median(err))}
        if elasticity is not None:
            out["elasticity_err_max"] = float(np.nanmax(np.abs(elasticity - exact)))
        return out

    rows = []

    def record(row):
        rows.append(row)
        print(json.dumps({"work_precision": row}), flush=True)

    for solver in engines:
        for tol in engine_tols:
            settings = dataclasses.replace(default, solver=solver, rtol=tol, atol=tol)
            for kind in kinds:
                run = engine(members, settings, sensitivity=SENSITIVITY if kind != "plain"
                             else None)  # fmt: skip
                seconds, (v, _, columns) = median_time(run, repeats)
                elasticity = None if kind == "plain" else np.stack(
                    [columns[f"d_v_plateau_d_{p}"] * members[p] / v for p in WRT], axis=1)
                record({"side": "engine", "solver": solver, "tol": tol, "kind": kind,
                        "seconds": seconds, "members_per_s": n / seconds,
                        "default": settings == default, **errors(v, elasticity)})  # fmt: skip
    for tol in cvodes_tols:
        for kind in kinds:
            if kind == "plain":
                solve = lambda tol=tol: cvodes.solve_members(members, t1=T1, rtol=tol, atol=tol)  # noqa: E731
            else:
                solve = lambda tol=tol: cvodes.solve_members_sensitivity(  # noqa: E731
                    members, WRT, t1=T1, rtol=tol, atol=tol)
            seconds, out = median_time(solve, repeats, warmup=False)
            elasticity = None if kind == "plain" else (
                out["d_v_end"] * np.stack([members[p] for p in WRT], axis=1)
                / out["v_end"][:, None])  # fmt: skip
            record({"side": "CVODES", "solver": "CVODES serial", "tol": tol, "kind": kind,
                    "seconds": seconds, "members_per_s": n / seconds, "default": tol == peer_tol,
                    **errors(out["v_end"], elasticity)})  # fmt: skip
    chosen = {}
    for side in ("engine", "CVODES"):
        within = [r for r in rows if r["side"] == side and r["kind"] == "plain"
                  and r["err_max"] <= ERROR_TARGET]  # fmt: skip
        if within:
            best = max(within, key=lambda r: r["members_per_s"])
            chosen[side] = {"solver": best["solver"], "tol": best["tol"]}
    return {"rows": rows, "chosen": chosen, "error_target": ERROR_TARGET,
            "reference_tol": REFERENCE_TOL, "elasticity_reference_tol": ELASTICITY_REFERENCE_TOL}


def sensitivity_rows(members, default, slots) -> dict:
    """The sensitivity solve (d v_plateau / d(m, C, E, σ0)) against the plain one, in
    alternating rounds, for the slot loop and the chunked path; and the derivatives'
    agreement between the two."""
    out = {"metrics": SENSITIVITY[0], "wrt": SENSITIVITY[1]}
    for batching, plain in (("slots", slots), ("chunks", engine(members, default, "chunks"))):
        sens = engine(members, default, batching, SENSITIVITY)
        sens()  # its compile
        rounds = side_by_side(lambda plain=plain: plain()[0], {"sensitivity": sens},
                              SIDE_BY_SIDE_ROUNDS, label=f"{batching} sensitivity")
        out[batching] = {"plain_s": float(np.median(rounds["seconds"]["engine"])),
                         "sensitivity_s": float(np.median(rounds["seconds"]["sensitivity"])),
                         "ratio": rounds["speedup_median"]["sensitivity"],
                         "ratios": rounds["speedup"]["sensitivity"]}  # fmt: skip
        out[f"{batching}_columns"] = sens()[2]
    a, b = out.pop("slots_columns"), out.pop("chunks_columns")
    out["max_elasticity_difference"] = float(max(
        np.nanmax(np.abs((a[f"d_v_plateau_d_{p}"] - b[f"d_v_plateau_d_{p}"]) * members[p]
                         / a["v_plateau"])) for p in SENSITIVITY[1]))  # fmt: skip
    print(json.dumps({"sensitivity": out}), flush=True)
    return out


def lockstep_rows(default) -> list[dict]:
    """Slot-steps ÷ the members' own steps of one process at 1,000 and 10,000 members."""
    rows = []
    for n in (1000, 10_000):
        members = four_param_members(n)
        for sens in (None, SENSITIVITY):
            run = engine(members, default, "slots", sens)
            seconds, (_, lock, _) = median_time(run, 1)
            row = {"members": n, "sensitivity": sens is not None, "lockstep": lock,
                   "seconds": seconds, "members_per_s": n / seconds}  # fmt: skip
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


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

