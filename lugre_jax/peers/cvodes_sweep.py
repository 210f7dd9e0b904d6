"""A sweep config solved with the CVODES peer, as a user would write it: the benchmark's peer.

    python -m lugre_jax.peers.cvodes_sweep CONFIG.toml --out DIR [--processes 2]
        [--rtol 1e-7] [--atol 1e-7] [--sensitivity]

The members are the project's (`sweep.sampling.blocks`, the other parameters from `[base]` and
Table 1), integrated to `[simulation] t1` by `cvodes.py` in spawned worker processes.
`DIR/results.parquet` has one row per member, in member order: `member`, the varied
parameters, `v_plateau` (v at t1), `status`, `num_steps` and, with `--sensitivity`,
`d_v_plateau_d_<name>` for each name of the config's `[sensitivity] wrt` (only v_plateau is
differentiated, whatever `metrics` says). `status` is "ok", "solver_failed" where CVODES gave
up, or "end_of_stroke" where x(t1) is past `[simulation] stop_fraction` of the stroke V0/A2
(the values of that row are meaningless: the peer has no end-of-stroke event).

Neither this process nor its workers import JAX. The members are checked as
`lugre-jax sweep` checks them (`sampling.check`: non-physical members and gates beyond the
stroke are refused, exit 2), so that both sides refuse and solve the same configs.
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
import time
from pathlib import Path

import numpy as np

from lugre_jax.peers import cvodes
from lugre_jax.solver.columns import derivative_name
from lugre_jax.solver.status import Status
from lugre_jax.sweep import config as sweep_config
from lugre_jax.sweep import sampling

EXIT_USAGE = 2
PARTS_PER_PROCESS = 4  # a few parts per worker, so that no worker waits long for the last one
METRIC = "v_plateau"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m lugre_jax.peers.cvodes_sweep",
        description="Solve a sweep config's members with SUNDIALS CVODES (CasADi).",
    )
    parser.add_argument("config", type=Path, help="sweep config (TOML)")
    parser.add_argument("--out", type=Path, required=True, help="folder for results.parquet")
    parser.add_argument("--processes", type=int, default=2, help="worker processes [2]")
    parser.add_argument("--rtol", type=float, default=1e-7, help="relative tolerance [1e-7]")
    parser.add_argument(
        "--atol", type=float, default=1e-7, help="absolute tolerance on scaled states [1e-7]"
    )
    parser.add_argument(
        "--sensitivity", action="store_true",
        help="also dv(t1)/dθ for the config's [sensitivity] wrt (forward sensitivities)",
    )  # fmt: skip
    return parser


def _solve_block(block, config, args, wrt, pool) -> dict[str, np.ndarray]:
    """One block of members solved on the pool: the result columns of its rows."""
    varied = [name for name in block if name != "member"]
    size = len(block["member"])
    base = config.base_values()
    members = {name: block[name] if name in varied else np.full(size, base[name])
               for name in cvodes.NAMES}  # fmt: skip
    common = (config.simulation.t1, args.rtol, args.atol)
    parallel = (args.processes, pool, PARTS_PER_PROCESS)
    if wrt:
        out = cvodes.solve_members_sensitivity_parallel(members, wrt, *common, *parallel)
    else:
        out = cvodes.solve_members_parallel(members, *common, *parallel)
    # CVODES integrates on past the end of the stroke (the volume V0 − A2·x reaches 0 at
    # x = V0/A2) into nonsense that is still finite: flag it as the project's solver does.
    stroke_used = out["x_end"] / (members["V0"] / members["A2"])
    labels = np.where(out["ok"], Status.OK.label, Status.SOLVER_FAILED.label)
    labels[out["ok"] & (stroke_used >= config.simulation.stop_fraction)] = (
        Status.END_OF_STROKE.label
    )
    columns = {"member": block["member"], **{name: block[name] for name in varied},
               METRIC: out["v_end"], "status": labels, "num_steps": out["num_steps"]}  # fmt: skip
    for k, name in enumerate(wrt):
        columns[derivative_name(METRIC, name)] = out["d_v_end"][:, k]
    return columns


def _write_parquet(columns: dict[str, list[np.ndarray]], path: Path) -> None:
    import pyarrow as pa  # here, not at module level: spawned workers import this module
    import pyarrow.parquet as pq

    table = pa.table({name: np.concatenate(parts) for name, parts in columns.items()})
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path)


def main(argv: list[str] | None = None) -> int:
    """Run the peer on a config; returns the exit code (0, or 2 for bad input)."""
    started = time.perf_counter()
    args = _parser().parse_args(argv)
    try:
        config = sweep_config.load_config(args.config)
        sampling.count(config)  # refuses a table without rows
        sampling.check(config)
    except sweep_config.ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.processes < 1:
        print("error: --processes must be at least 1", file=sys.stderr)
        return EXIT_USAGE
    wrt: tuple[str, ...] = ()
    if args.sensitivity:
        if config.sensitivity is None:
            print(f"error: {args.config}: --sensitivity needs a [sensitivity] table with wrt",
                  file=sys.stderr)  # fmt: skip
            return EXIT_USAGE
        wrt = config.sensitivity.wrt

    # The pool first: its workers start (and build their CasADi function) while this process
    # imports SciPy and generates the members.
    common = (config.simulation.t1, args.rtol, args.atol)
    build, build_args = (
        (cvodes.build_sensitivity, (*common, wrt)) if wrt else (cvodes.build_integrator, common)
    )
    context = multiprocessing.get_context("spawn")
    results: dict[str, list[np.ndarray]] = {}
    with context.Pool(args.processes, initializer=build, initargs=build_args) as pool:
        for block in sampling.blocks(config):
            for name, values in _solve_block(block, config, args, wrt, pool).items():
                results.setdefault(name, []).append(values)

    path = args.out / "results.parquet"
    _write_parquet(results, path)
    n_members = sum(len(ids) for ids in results["member"])
    failed = int(sum((labels != Status.OK.label).sum() for labels in results["status"]))
    wall = time.perf_counter() - started
    kind = "with sensitivities" if wrt else "plain"
    print(f"cvodes_sweep: {n_members} members ({kind}, {failed} not ok) on {args.processes} "
          f"processes in {wall:.2f} s wall → {path}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
