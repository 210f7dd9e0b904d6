"""lugre-jax: simulate a hydraulic cylinder with LuGre friction, one member or sweeps of
thousands, with sensitivities of every output to every parameter.

Each command imports only what it needs, so `--help` and bad input answer at once.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .errors import UsageError

EXIT_USAGE = 2
EXIT_FAILED = 1
# Commands that solve in this process: equinox's runtime checks become NaN (each member
# reports its own status) and traces can be exported for the next process (`compiled.py`);
# equinox reads EQX_ON_ERROR once, at import, so it is set before anything imports it.
_SOLVER_ENVIRONMENT = {"simulate", "steady", "sweep", "bench", "design", "reproduce",
                       "compare", "classic", "report"}  # fmt: skip


def _params_from_sets(assignments: Sequence[str]):
    from .model.params import Params, parse_assignment

    values = dict(parse_assignment(text) for text in assignments)
    return Params.from_mapping(values)


def cmd_simulate(args) -> int:
    from .model.friction import passivity_warning
    from .model.params import parse_assignment
    from .solver.member import simulate

    params = _params_from_sets(args.set)
    if args.friction == "lugre" and (warning := passivity_warning(params)):
        print(f"lugre-jax: warning: {warning}", file=sys.stderr)
    result = simulate(params, t1=args.t1, solver=args.solver, rtol=args.rtol, atol=args.atol,
                      friction=args.friction)  # fmt: skip
    wrote = []
    if args.out:
        _write_trajectory_csv(result.trajectory, Path(args.out))
        wrote.append(args.out)
    if args.plot:
        from . import plots

        given = {name: getattr(params, name) for name, _ in map(parse_assignment, args.set)}
        plots.trajectory(result.trajectory, args.plot, title=plots.member_title(
            "lugre-jax simulate", given, result.metrics["status"]))  # fmt: skip
        wrote.append(args.plot)
    for path in wrote:  # on stderr under --json, whose stdout is the one JSON object
        print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    from .model.names import unit, unit_for_people

    note = _gate_note(result.metrics, args.t1)
    if args.json:  # SI, as every table (pressures in Pa), with a `units` object
        from .sweep.uncertainty import json_safe

        out = {**result.metrics, "units": {k: unit(k) for k in result.metrics}}
        print(json.dumps(json_safe({**out, **({"note": note} if note else {})})))
    else:  # for people: pressures in bar
        width = max(map(len, result.metrics))
        for key, value in result.metrics.items():
            shown, factor = unit_for_people(key)
            text = f"{value * factor:.6g} {shown}" if isinstance(value, float) else f"{value}"
            print(f"{key:<{width}}  {text}".rstrip())
        if note:
            print(f"note: {note}")
    return 0


def _gate_note(metrics: dict, t1: float) -> str | None:
    """Why a gate time is missing, where the run reached t1 or the end of the stroke."""
    missing = [k for k, v in metrics.items() if k.startswith("t_gate") and math.isnan(v)]
    if not missing or metrics["status"] not in ("ok", "end_of_stroke"):
        return None
    return (f"{', '.join(missing)} null: the piston did not pass both of its gates before "
            f"the run ended (t_end = {metrics['t_end']:.3g} s, x_end = "
            f"{metrics['x_end']:.3g} m; default gates 50-110 mm); raise --t1 (e.g. --t1 3) "
            "or choose a faster member (e.g. --set m=120)")  # fmt: skip


def _write_trajectory_csv(trajectory, path: Path) -> None:
    import pandas as pd

    path.parent.mkdir(parents=True, exist_ok=True)
    columns = ["t", "x", "v", "a", "z", "p2", "F", "Q"]
    pd.DataFrame({k: trajectory[k] for k in columns}).to_csv(
        path, index=False, float_format="%.10g"
    )


def cmd_steady(args) -> int:
    from .model.names import (
        ALL_NAMES,
        DEFAULTS,
        PARAM_NAMES,
        UNITS,
        ParameterError,
        parse_assignment,
        physical_problems,
    )  # fmt: skip
    from .model.steady import steady_summary

    values = {**DEFAULTS, **dict(parse_assignment(text) for text in args.set)}
    if problems := physical_problems(values):
        raise ParameterError(problems[0])
    names = ALL_NAMES if args.all else PARAM_NAMES
    out = steady_summary(values, tuple(names), args.friction)
    if not out["converged"]:
        print("no sliding steady state: the load does not overcome Coulomb friction "
              "((m0 + m)·g <= Fc)")  # fmt: skip
        return 1
    out.pop("converged")
    if args.json:  # z_plateau null: a friction model without bristle state
        from .sweep.uncertainty import json_safe

        print(json.dumps(json_safe(out)))
        return 0
    print(f"v_plateau   {out['v_plateau']:.9g} m/s")
    print(f"p2_plateau  {out['p2_plateau']:.9g} Pa")
    print(f"F_plateau   {out['F_plateau']:.9g} N")
    if math.isnan(out["z_plateau"]):
        print(f"z_plateau   - ({args.friction} friction has no bristle state)")
    else:
        print(f"z_plateau   {out['z_plateau']:.9g} m")
    print("\nelasticity (theta/v)·dv/dtheta, exact (implicit function theorem):")
    print(f"{'param':<8} {'value':>12} {'unit':<16} {'elasticity':>12}")
    for name in names:
        print(f"{name:<8} {values[name]:>12.6g} {UNITS[name]:<16} "
              f"{out['elasticities'][name]:>12.6f}")  # fmt: skip
    return 0


def cmd_report(args) -> int:
    from .studies.report import write_report
    from .sweep.store import SweepStore

    if damaged := SweepStore(args.dir).unreadable_table():  # named here, not by pyarrow
        path, reason = damaged
        raise UsageError(f"{path}: {reason}; `lugre-jax sweep CONFIG --out {args.dir} "
                         "--resume` assembles the table again from its parts")  # fmt: skip
    import time

    started = time.time()
    try:
        path = write_report(args.dir)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    written = sorted(f.name for f in path.parent.iterdir() if f.stat().st_mtime >= started - 1)
    print(f"wrote {path.parent}/: " + ", ".join(written))
    return 0


def cmd_compare_sweeps(args) -> int:
    from .studies.compare_sweeps import compare_sweeps
    from .sweep.results import NotASweep

    try:
        path = compare_sweeps(args.dir_a, args.dir_b, args.out)
    except NotASweep as exc:
        raise UsageError(str(exc)) from None
    written = sorted(f.name for f in path.parent.iterdir()
                     if f.name in ("compare.md", "compare.csv", "elasticities.csv",
                                   "distributions.png"))  # fmt: skip
    print(f"wrote {path.parent}/: " + ", ".join(written))
    return 0


def cmd_export(args) -> int:
    from .sweep.results import NotASweep, export_csv

    try:
        path = export_csv(args.dir, args.csv)
    except NotASweep as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def cmd_design(args) -> int:
    from .studies.design import load_design, run_design

    result = run_design(load_design(args.config), args.out)
    fitted = ", ".join(f"{k} = {v:.6g}" for k, v in result["fitted"].items())
    iterations = result["iterations"]  # a count, or the list of iterates
    count = len(iterations) if isinstance(iterations, list) else iterations
    print(f"{result['kind']}: {fitted}; status {result['status']}, "
          f"{count} iterations; wrote {args.out}/design.json")  # fmt: skip
    # A variable at a bound is worth a note even where the study is "ok".
    unsettled = result.get("status") not in ("ok", None) or result.get("at_bounds")
    if unsettled and result.get("note"):
        print(f"lugre-jax: note: {result['note']}", file=sys.stderr)
    return 0


def cmd_classic(args) -> int:
    from .experiments import classic

    summary = classic.run(args.name, args.out)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list | dict)},
                     default=str))  # fmt: skip
    print(f"wrote {args.out}/{args.name}.csv and {args.name}.png")
    return 0


def cmd_compare(args) -> int:
    from .experiments.compare import compare

    table = compare(args.out, _params_from_sets(args.set))
    print(table.to_string(index=False))
    print(f"wrote {args.out}/compare.md")
    return 0


def cmd_bench(args) -> int:
    from . import bench

    if args.render:
        try:
            bench.render(args.out, args.readme)
        except FileNotFoundError as exc:
            raise UsageError(f"nothing to render: {exc}") from None
        print(f"wrote {args.out}/bench.md and plots" + (f", {args.readme}" if args.readme else ""))
        return 0
    if args.readme is not None and not Path(args.readme).is_file():
        raise UsageError(f"{args.readme}: no such file")  # before the long run, not after
    try:
        import casadi  # noqa: F401
    except ImportError:
        raise UsageError("bench needs the CVODES peer: pip install -e '.[bench]'") from None
    sections = tuple(args.only) if args.only else None
    result = bench.run_bench(args.out, quick=args.quick, readme=args.readme, sections=sections)
    print(f"wrote {args.out}/bench.json, bench.md and plots ({', '.join(result['sections'])})")
    return 0


def cmd_reproduce(args) -> int:
    from .experiments.reproduce import reproduce

    summary = reproduce(args.out)
    plateau = 1e3 * summary["table1_steady_plateau_m_per_s"]
    print(
        f"wrote {args.out}: plateau (Table 1) {plateau:.3f} mm/s, paper 61 mm/s; "
        f"C for 61 mm/s = {summary['C_for_reported_plateau']:.4g}"
    )
    return 0


def cmd_sweep(args) -> int:
    local = None
    if args.scheduler is not None:
        from .sweep.dask_local import start_local

        # local:N's workers before anything else: their zygote's imports (distributed,
        # JAX) are the longest step of its start-up. It reaches out to nothing.
        local = start_local(args.scheduler)
    try:
        config, executor = _sweep_setup(args, local)
    except BaseException:
        if local is not None:
            local.close()
        raise
    from .studies.sweep_outputs import run_sweep  # the engine's, with its figure

    try:
        result = run_sweep(config, args.out, resume=args.resume, replace=args.replace,
                           executor=executor, progress=not args.no_progress,
                           plots=not args.no_plots, extend=args.extend or 0)  # fmt: skip
    finally:
        if executor is not None:
            executor.close()
    _report_sweep(result, args)
    return 0


def _sweep_setup(args, local):
    """The config of `lugre-jax sweep`, and its Dask executor (None: the sweep's own)."""
    from .sweep import load_config

    overrides = {}
    if args.workers is not None:
        overrides["execution.workers"] = args.workers
    if args.chunk_size is not None:
        overrides["execution.chunk_size"] = args.chunk_size
    config = load_config(args.config, overrides)
    if args.extend == 0:
        raise UsageError("--extend N needs N ≥ 1 (the members to add)")
    if args.extend is not None and (args.replace or args.resume):
        raise UsageError("--extend continues a finished sweep: without --resume or --replace")
    executor = None
    if args.scheduler is not None:
        from .sweep import extend, sampling
        from .sweep.engine import make_executor, session_spec
        from .sweep.store import SweepStore

        # Check the config and DIR before reaching out to a cluster.
        store = SweepStore(args.out)
        if args.extend:
            held = extend.held(config, store)
            grown = extend.grown(config, store, args.extend)
            sampling.check(grown)
            store.check(held.sha256(), sampling.count(held), resume=True)
        else:
            held = extend.held(config, store) if args.resume else config
            sampling.check(held)
            store.check(held.sha256(), sampling.count(held), resume=args.resume,
                        replace=args.replace)  # fmt: skip
        with _tls(args):
            executor = make_executor(0, scheduler=args.scheduler, spec=session_spec(config),
                                     local=local)  # fmt: skip
        for worker, problems in executor.problems.items():
            for problem in problems:
                print(f"lugre-jax: warning: Dask worker {worker}: {problem} (start workers "
                      "with `lugre-jax worker ADDRESS`)", file=sys.stderr)  # fmt: skip
    elif config.execution.workers == 0:
        from .runtime import configure

        configure()  # this process solves: float64, the compilation cache
    return config, executor


def _tls(args):
    """The Dask config of `--tls-*` (`dask_local.tls_config`), for the client made within;
    a no-op without them."""
    import contextlib

    from .sweep.dask_local import tls_config

    settings = tls_config(args.tls_ca_file, args.tls_cert, args.tls_key)
    if not settings:
        return contextlib.nullcontext()
    if not args.scheduler.strip().startswith("tls://"):
        raise UsageError("--tls-ca-file, --tls-cert and --tls-key need a tls://HOST:PORT "
                         "scheduler")  # fmt: skip
    import dask
    import distributed  # noqa: F401 - its config first, else leaving `set` would drop it

    return dask.config.set(settings)


def _report_sweep(result, args) -> None:
    run = result.run
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(run["status_counts"].items()))
    if run["solved_this_run"]:
        # Both rates, named: the bar shows the second (its mean since it appeared).
        whole = run["solved_this_run"] / run["wall_seconds"]
        speed = (f"{run['members_per_second']:.0f} members/s while solving, {whole:.1f} "
                 "members/s over the whole run, start-up and compiling included")  # fmt: skip
    else:
        speed = "all members were already solved"
    print(f"{run['members']} members in {run['wall_seconds']:.1f} s ({speed}); status: {counts}")
    wrote = [run["results"], str(result.store.run_path)]
    if result.store.global_path.exists():
        wrote.append(str(result.store.global_path))
    if not args.no_plots and result.store.plots_dir.exists():
        wrote.append(f"{result.store.plots_dir}/")
    print("wrote " + ", ".join(wrote))
    for note in run.get("notes", []):
        print(f"lugre-jax: note: {note}", file=sys.stderr)


def cmd_cache(args) -> int:
    """`lugre-jax cache info|clear|prune`: the compilation cache (`lugre_jax/cache.py`)."""
    from . import cache
    from .runtime import cache_dir

    root = cache_dir()
    if root is None:
        print("the cache is off (LUGRE_JAX_CACHE=off)")
        return 0
    limit = cache.bound_bytes()
    if args.action == "clear":
        count, size = cache.clear(root) if root.is_dir() else (0, 0)
        print(f"removed {count} entries ({cache.human(size)}) from {root}")
        return 0
    if args.action == "prune":
        removed = cache.prune(root) if root.is_dir() else []
        print(f"removed {len(removed)} entries ({cache.human(sum(e.size for e in removed))}) "
              f"that version {cache.source_tag()} does not use from {root}")  # fmt: skip
        return 0
    info = cache.summary(root)
    bound = "no bound" if limit is None else f"bound {cache.human(limit)}"
    print(f"{root}: {cache.human(info['bytes'])} ({bound}, {cache.MAX_VARIABLE})")
    if info["versions"]:
        print(f"{'version':<14} {'entries':>7} {'size':>10}  last used")
    notes = {info["installed"]: "the installed version", cache.OLDER: "before versions were "
             "named", cache.UNVERSIONED: "plain jit compiles", cache.SAMPLES: "Sobol points",
             cache.TEMPORARY: "being written, or left by a killed process"}  # fmt: skip
    for version, row in sorted(info["versions"].items(), key=lambda kv: -kv[1]["used"]):
        used = time.strftime("%Y-%m-%d %H:%M", time.localtime(row["used"]))
        note = f"  ({notes[version]})" if version in notes else ""
        print(f"{version:<14} {row['entries']:>7} {cache.human(row['bytes']):>10}  {used}{note}")
    return 0


def cmd_worker(args) -> int:
    """`dask worker` set up for lugre-jax: one thread, the environment before JAX, a core
    of its own (`dask_preload`). This process becomes it (exec), so signals sent to it
    reach the worker."""
    from .runtime import PIN_VARIABLE, worker_environment
    from .sweep.dask_local import TLS_FLAGS, interface_toward

    # ADDRESS takes everything after it (argparse's REMAINDER, which drops a `--` right
    # after it): this command's own options among them are its own, the rest and all
    # after a `--` are `dask worker`'s.
    own, extra = args.dask, []
    if "--" in own:
        own, extra = own[: own.index("--")], own[own.index("--") + 1 :]
    if own:
        _, unknown = _worker_flags(_Parser(prog="lugre-jax worker")).parse_known_args(
            own, namespace=args)  # fmt: skip
        extra = [*unknown, *extra]
    tls = [arg for name, flag in TLS_FLAGS.items()
           if (path := getattr(args, f"tls_{name}")) for arg in (flag, path)]  # fmt: skip
    # Listen on the interface that reaches the scheduler, not on every interface (Dask's
    # default), unless told where.
    told = any(arg.split("=")[0] in ("--host", "--listen-address", "--interface")
               for arg in extra)  # fmt: skip
    host = None if told else interface_toward(args.scheduler)
    command = [sys.executable, "-m", "distributed.cli.dask_worker", args.scheduler,
               "--nthreads", "1", "--nworkers", str(args.nworkers),
               "--preload", "lugre_jax.sweep.dask_preload", *tls,
               *(["--host", host] if host else []), *extra]  # fmt: skip
    pin = {PIN_VARIABLE: "0"} if args.no_pin else {}
    os.execve(sys.executable, command, {**os.environ, **worker_environment(), **pin})


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def _count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {text}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too; keep it short)
        raise UsageError(message)


_BENCH_SECTIONS = ("endtoend", "startup", "solvers")  # bench.SECTIONS, without importing it


def _tls_flags(parser, whose: str) -> None:
    """Dask's TLS options, named as `dask scheduler` and `dask worker` name them."""
    parser.add_argument("--tls-ca-file", metavar="CA.pem",
                        help="a tls:// cluster's CA certificate (Dask's distributed.comm.tls)")
    parser.add_argument("--tls-cert", metavar="CERT.pem", help=f"{whose} certificate")
    parser.add_argument("--tls-key", metavar="KEY.pem", help=f"{whose} private key")


def _worker_flags(parser) -> argparse.ArgumentParser:
    """`lugre-jax worker`'s own options, also where given after ADDRESS (`cmd_worker`)."""
    parser.add_argument("--nworkers", type=_count, default=1, metavar="N",
                        help="worker processes on this machine (one per core, say; default 1)")
    parser.add_argument("--no-pin", action="store_true",
                        help="leave each worker free to run on any core (default: each "
                        "pinned to a core no other lugre-jax worker here holds, while one "
                        "is free)")  # fmt: skip
    _tls_flags(parser, "the workers'")
    return parser


def build_parser() -> argparse.ArgumentParser:
    from .defaults import API
    from .model.names import FRICTION_MODELS
    from .solver.settings import SOLVER_NAMES

    parser = _Parser(prog="lugre-jax", description=__doc__.split("\n\n")[0],
                     formatter_class=argparse.RawDescriptionHelpFormatter,
                     epilog="Run 'lugre-jax COMMAND --help' for a command's options.")  # fmt: skip
    parser.add_argument("--version", action="version", version=f"lugre-jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser,
                                metavar="COMMAND")  # fmt: skip

    sim = sub.add_parser("simulate", help="simulate one member: metrics, trajectory, plot",
                         description="Simulate one member from rest and print its metrics.")
    sim.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                     help="a parameter other than Table 1's (repeatable), e.g. --set m=90")
    sim.add_argument("--t1", type=_positive_float, default=API["t1"],
                     help=f"end time [s] (default {API['t1']:g})")
    sim.add_argument("--solver", default=API["solver"], choices=SOLVER_NAMES,
                     help=f"a Kvaerno solver, diffrax's or fused (default {API['solver']})")
    sim.add_argument("--rtol", type=_positive_float, default=API["rtol"],
                     help=f"relative tolerance (default {API['rtol']:g})")
    sim.add_argument("--atol", type=_positive_float, default=API["atol"],
                     help=f"absolute tolerance, on the scaled states (default {API['atol']:g})")
    sim.add_argument("--friction", default=API["friction"], choices=FRICTION_MODELS,
                     help=f"friction model (default {API['friction']})")
    sim.add_argument("--out", metavar="FILE.csv", help="write the trajectory t,x,v,a,z,p2,F,Q "
                     "in SI units: s, m, m/s, m/s^2, m, Pa, N, m^3/s")
    sim.add_argument("--plot", metavar="FILE.png", help="plot the trajectory")
    sim.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    sim.set_defaults(func=cmd_simulate)

    sw = sub.add_parser("sweep", help="run every member of a sweep config (TOML)",
                        description="Run every member of a sweep config into DIR: "
                        "results.parquet, run.json, plots/ (docs/sweeps.md).")  # fmt: skip
    sw.add_argument("config", metavar="CONFIG.toml")
    sw.add_argument("--out", required=True, metavar="DIR",
                    help="output directory (required: new or empty, or a sweep to resume)")
    sw.add_argument("--resume", action="store_true",
                    help="continue a sweep interrupted in DIR (every member exactly once)")
    sw.add_argument("--extend", type=_count, metavar="N",
                    help="add N members to the finished sobol, lhs or random sweep DIR holds "
                    "(only they are solved; the summary is computed again)")
    sw.add_argument("--replace", action="store_true",
                    help="remove the sweep DIR holds and start over (with --resume: only "
                    "if it is of another config)")
    sw.add_argument("--workers", type=_count, metavar="N",
                    help="worker processes (default: [execution] workers, 2); 0: this process")
    sw.add_argument("--chunk-size", type=_count, metavar="K",
                    help="members per chunk with [execution] batching = 'chunks' (default: "
                    "[execution] chunk_size, 256)")
    sw.add_argument("--scheduler", metavar="ADDRESS",
                    help="solve on a Dask cluster: tcp://HOST:8786 or tls://HOST:8786, or "
                    "local:N for N local worker processes")  # fmt: skip
    _tls_flags(sw, "this client's")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--no-plots", action="store_true", help="no DIR/plots/")
    sw.set_defaults(func=cmd_sweep)

    st = sub.add_parser("steady", help="the exact plateau and its elasticities",
                        description="The exact steady state (a root find, no ODE) and the "
                        "elasticity of the plateau velocity to every parameter.")  # fmt: skip
    st.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a parameter other than Table 1's (repeatable), e.g. --set m=90")
    st.add_argument("--all", action="store_true", help="include the regularization constants")
    st.add_argument("--friction", default=API["friction"], choices=FRICTION_MODELS,
                    help=f"friction model (default {API['friction']}; coulomb and stribeck "
                    "have no z_plateau)")
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=cmd_steady)

    rp = sub.add_parser("report", help="tables and charts of a finished sweep (DIR/report/)",
                        description="Tables and charts of the finished sweep in DIR, into "
                        "DIR/report/ (report.md, PNGs, CSVs; replaced each time): where the "
                        "members ended, each metric asked for, the sensitivities as a tornado "
                        "in the metric's unit, the uncertainty summary and Sobol indices. "
                        "Every statistic is over the members with a value.")  # fmt: skip
    rp.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")
    rp.set_defaults(func=cmd_report)

    cs = sub.add_parser("compare-sweeps", help="two finished sweeps side by side",
                        description="Compare two finished sweeps of the same varied "
                        "parameters: each shared metric's distributions overlaid, the shift "
                        "(B - A) of its median and quantiles with 95 % intervals, the "
                        "elasticities side by side.")  # fmt: skip
    cs.add_argument("dir_a", metavar="DIR_A", help="sweep A (the reference)")
    cs.add_argument("dir_b", metavar="DIR_B", help="sweep B")
    cs.add_argument("--out", required=True, metavar="DIR",
                    help="where compare.md, compare.csv and distributions.png go")
    cs.set_defaults(func=cmd_compare_sweeps)

    ex = sub.add_parser("export", help="a finished sweep's table as CSV, units in the header",
                        description="Write the whole results table of the finished sweep in "
                        "DIR as CSV, each header cell 'name [unit]' (SI: pressures in Pa, as "
                        "the parquet table).")  # fmt: skip
    ex.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")
    ex.add_argument("--csv", required=True, metavar="FILE", help="the CSV to write")
    ex.set_defaults(func=cmd_export)

    de = sub.add_parser("design", help="calibrate to measurements, or meet a target plateau",
                        description="A gradient-based design study through the solver: "
                        "calibration to measured gate times, a target plateau, a robust or "
                        "a Bayesian design (docs/sensitivities.md); writes "
                        "DIR/design.json.")  # fmt: skip
    de.add_argument("config", metavar="CONFIG.toml", help="the design study's config")
    de.add_argument("--out", required=True, metavar="DIR", help="output directory")
    de.set_defaults(func=cmd_design)

    cl = sub.add_parser("classic", help="the classic LuGre experiments (Canudas de Wit 1995)",
                        description="Run one of the classic LuGre experiments (Canudas de Wit "
                        "et al. 1995) and write its CSV and figure into DIR "
                        "(docs/friction.md).")  # fmt: skip
    cl.add_argument("name", choices=["stick-slip", "presliding", "lag", "breakaway"])
    cl.add_argument("--out", default="results/classic", metavar="DIR",
                    help="output directory (default results/classic)")
    cl.set_defaults(func=cmd_classic)

    cm = sub.add_parser("compare", help="the cylinder with each friction model, overlaid",
                        description="Simulate the cylinder with each friction model (lugre, "
                        "coulomb, stribeck, dahl) and overlay them: compare.md and figures "
                        "in DIR.")  # fmt: skip
    cm.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                    help="a parameter other than Table 1's (repeatable)")
    cm.add_argument("--out", default="results/compare", metavar="DIR",
                    help="output directory (default results/compare)")
    cm.set_defaults(func=cmd_compare)

    be = sub.add_parser("bench", help="this project against CVODES, same members, one run",
                        description="Benchmark whole processes against SUNDIALS CVODES on the "
                        "same members (about 15 minutes; --quick: a smoke test): bench.json, "
                        "bench.md and plots in DIR (docs/performance.md).")  # fmt: skip
    be.add_argument("--quick", action="store_true", help="a smoke test: few members, 1 repeat")
    be.add_argument("--out", default="results/bench", metavar="DIR",
                    help="output directory (default results/bench)")
    be.add_argument("--readme", metavar="FILE", help="regenerate FILE's bench table "
                    "(between <!-- bench:begin --> and <!-- bench:end -->)")  # fmt: skip
    be.add_argument("--only", action="append", choices=_BENCH_SECTIONS,
                    help="run only this section (repeatable)")
    be.add_argument("--render", action="store_true",
                    help="no run: rewrite bench.md, plots (and --readme) from DIR/bench.json")
    be.set_defaults(func=cmd_bench)

    wk = sub.add_parser("worker", help="start Dask workers for sweeps (--scheduler ADDRESS)",
                        description="Start `dask worker` processes set up for lugre-jax "
                        "sweeps: one thread each, one XLA thread, equinox's checks as NaN "
                        "(docs/performance.md).")  # fmt: skip
    wk.add_argument("scheduler", metavar="ADDRESS",
                    help="the scheduler, tcp://HOST:8786 or tls://HOST:8786")
    _worker_flags(wk)
    wk.add_argument("dask", nargs=argparse.REMAINDER, metavar="...",
                    help="further `dask worker` options, after --")
    wk.set_defaults(func=cmd_worker)

    ca = sub.add_parser("cache", help="the compilation cache: info, clear, prune",
                        description="The cache of compiled solves ($LUGRE_JAX_CACHE, else "
                        "~/.cache/lugre_jax/jax_cache), kept within $LUGRE_JAX_CACHE_MAX "
                        "(default 2G) by removing what was used least recently.")  # fmt: skip
    ca.add_argument("action", choices=["info", "clear", "prune"],
                    help="info: size and entries by source version; clear: remove them all; "
                    "prune: keep only what the installed version uses")  # fmt: skip
    ca.set_defaults(func=cmd_cache)

    rep = sub.add_parser("reproduce", help="the paper's figures and tables, and where they differ",
                         description="Redraw the paper's figures and its Table 1 plateau, "
                         "and state where the paper disagrees with itself "
                         "(docs/model.md).")  # fmt: skip
    rep.add_argument("--out", default="results/paper", metavar="DIR",
                     help="output directory (default results/paper)")
    rep.set_defaults(func=cmd_reproduce)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command in _SOLVER_ENVIRONMENT and "equinox" not in sys.modules:
            from .runtime import worker_environment

            os.environ.update(worker_environment())
        if os.environ.get("LUGRE_JAX_CACHE_MAX"):  # checked once here, used by every process
            from .cache import bound_bytes

            bound_bytes()
        if args.command not in ("sweep", "worker", "cache", "export",
                                "compare-sweeps"):  # fmt: skip
            from .runtime import configure

            configure()
        return args.func(args)
    except KeyboardInterrupt:
        print("lugre-jax: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        from .sweep.engine import SweepInterrupted
        from .sweep.executors import SweepFailed
        from .sweep.store import WriteFailed

        if isinstance(exc, SweepInterrupted):
            print(f"lugre-jax: {exc}", file=sys.stderr)
            return 130
        if isinstance(exc, WriteFailed | SweepFailed):
            print(f"lugre-jax: error: {exc}; the finished members are saved: fix it and "
                  "run again with --resume", file=sys.stderr)  # fmt: skip
            return EXIT_FAILED
        if isinstance(exc, UsageError):  # the user's mistake: every project exception
            print(f"lugre-jax: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        # Anything else is a bug, whatever its type (a ValueError too): its traceback.
        import traceback

        traceback.print_exc()
        print(f"lugre-jax: internal error ({type(exc).__name__}): a bug in lugre-jax "
              f"{__version__}, not in your input; please report it with the traceback "
              "above and the command that gave it", file=sys.stderr)  # fmt: skip
        return EXIT_FAILED


def run(argv: Sequence[str] | None = None) -> None:
    """The `lugre-jax` command: `main`, then exit at once. Everything is written by then;
    the interpreter's teardown of the modules loaded (pandas, pyarrow and matplotlib in a
    sweep, JAX in `simulate`) would take another 0.2-0.5 s. `main` has printed a bug's
    traceback by then (exit code 1)."""
    code = main(argv)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:  # e.g. a closed pipe: nothing more can be said
        pass
    os._exit(code)


if __name__ == "__main__":
    run()
