"""Run every member of a sweep config into DIR: results.parquet, run.json, plots/
(docs/sweeps.md)."""

from __future__ import annotations

import sys

from ..errors import UsageError
from . import arguments


def add(sub) -> None:
    sw = arguments.command(sub, "sweep", "run every member of a sweep config (TOML)", __doc__,
                           run)  # fmt: skip
    sw.add_argument("config", metavar="CONFIG.toml")
    arguments.add_out(sw, help="output directory (required: new or empty, or a sweep to resume)")
    sw.add_argument("--resume", action="store_true",
                    help="continue a sweep interrupted in DIR (every member exactly once)")
    sw.add_argument("--extend", type=arguments.count, metavar="N",
                    help="add N members to the finished sobol, lhs or random sweep DIR holds "
                    "(only they are solved; the summary is computed again)")
    sw.add_argument("--replace", action="store_true",
                    help="remove the sweep DIR holds and start over (with --resume: only "
                    "if it is of another config)")
    arguments.add_overrides(sw, "sweep.n=512")
    sw.add_argument("--workers", type=arguments.count, metavar="N",
                    help="worker processes (default: [execution] workers, 2); 0: this process")
    sw.add_argument("--chunk-size", type=arguments.count, metavar="K",
                    help="members per chunk, batching = 'chunks' (default chunk_size, 256)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="solve on a Dask cluster: tcp://HOST:8786 or tls://HOST:8786, or "
                    "local:N for N local worker processes")  # fmt: skip
    arguments.add_tls(sw, "this client's")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--no-plots", action="store_true", help="no DIR/plots/")


def run(args) -> int:
    local = None
    if args.scheduler is not None:
        from ..execution.dask_local import start_local

        # local:N's workers before anything else: their zygote's imports (distributed,
        # JAX) are the longest step of its start-up. It reaches out to nothing.
        local = start_local(args.scheduler)
    try:
        config, executor = _setup(args, local)
    except BaseException:
        if local is not None:
            local.close()
        raise
    from ..studies.sweep_outputs import run_sweep  # the engine's, with its figure

    try:
        result = run_sweep(config, args.out, resume=args.resume, replace=args.replace,
                           executor=executor, progress=not args.no_progress,
                           plots=not args.no_plots, extend=args.extend or 0)  # fmt: skip
    finally:
        if executor is not None:
            executor.close()
    _report(result, args)
    return 0


def _setup(args, local):
    """The config of `lugre-jax sweep`, and its Dask executor (None: the sweep's own)."""
    from ..sweep import load_config, plan

    overrides = arguments.overrides_from(args.overrides)
    if args.workers is not None:
        overrides["execution.workers"] = args.workers
    if args.chunk_size is not None:
        overrides["execution.chunk_size"] = args.chunk_size
    config = load_config(args.config, overrides)
    if args.extend == 0:
        raise UsageError("--extend N needs N ≥ 1 (the members to add)")
    if args.scheduler is None:
        if config.execution.workers == 0:
            from ..runtime import configure

            configure()  # this process solves: float64, the compilation cache
        return config, None  # `run_sweep` plans, and starts its own workers
    from ..sweep.engine import make_executor, session_spec

    # Every check before reaching out to a cluster.
    plan(config, args.out, resume=args.resume, replace=args.replace, extend=args.extend or 0)
    with arguments.tls_client(args):
        executor = make_executor(0, scheduler=args.scheduler, spec=session_spec(config),
                                 local=local)  # fmt: skip
    for worker, problems in executor.problems.items():
        for problem in problems:
            print(f"lugre-jax: warning: Dask worker {worker}: {problem} (start workers "
                  "with `lugre-jax worker ADDRESS`)", file=sys.stderr)  # fmt: skip
    return config, executor


def _report(result, args) -> None:
    run = result.run
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(run["status_counts"].items()))
    if run["solved_this_run"]:
        # Both rates, named: the bar shows the second (its mean since it appeared).
        whole = run["solved_this_run"] / run["wall_seconds"]
        speed = (f"{run['members_per_second']:.0f} members/s while solving, {whole:.1f} "
                 "members/s over the whole run, start-up and compiling included")  # fmt: skip
    else:
        speed = "all members were already solved"
    members = f"{run['members']} members"
    if run.get("extended_by"):  # the members this run added, and the sweep they make
        members = f"{run['extended_by']} new, {run['members']} in all,"
    print(f"{members} in {run['wall_seconds']:.1f} s ({speed}); status: {counts}")
    for metric, p in (run.get("spec") or {}).items():
        print(_spec_line(metric, p))
    wrote = [run["results"], str(result.store.run_path)]
    if result.store.global_path.exists():
        wrote.append(str(result.store.global_path))
    if not args.no_plots and result.store.plots_dir.exists():
        wrote.append(f"{result.store.plots_dir}/")
    print("wrote " + ", ".join(wrote))
    for note in run.get("notes", []):
        print(f"lugre-jax: note: {note}", file=sys.stderr)


def _spec_line(metric: str, p: dict) -> str:
    """P(metric in spec) with its 95 % interval, over the members with a value (run.json's
    `spec`), and the spec in the unit shown to people."""
    from ..model.names import unit_for_people

    shown, factor = unit_for_people(metric)
    bounds = [f"{p['low'] * factor:g} {shown} ≤" if p["low"] is not None else "",
              metric, f"≤ {p['high'] * factor:g} {shown}" if p["high"] is not None else ""]
    if p["probability"] is None:
        return f"P({metric} in spec): no member has a value"
    lo, hi = p["interval"]
    missing = sum(p.get("missing", {}).values())
    without = f"; {missing} without a value" if missing else ""
    return (f"P({metric} in spec) = {p['probability']:.3f}, 95 % interval {lo:.3f} to "
            f"{hi:.3f} ({p['inside']} of {p['members']} members with "
            f"{' '.join(b for b in bounds if b)}{without})")
