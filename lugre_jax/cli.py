"""The `lugre-jax` command: a thin layer over the Python API."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Sequence
from pathlib import Path

EXIT_USAGE = 2
# Commands whose solves run with equinox's runtime checks turned into NaN (each member
# reports its own status instead), which also lets their traces be exported and loaded
# by the next process (`compiled.py`). Equinox reads EQX_ON_ERROR once, at import.
_SOLVER_ENVIRONMENT = {"simulate", "sweep", "bench"}


class UsageError(Exception):
    """Bad input: reported as one line on stderr with exit code 2."""


def _params_from_sets(assignments: Sequence[str]):
    from .model.params import Params, parse_assignment

    values = dict(parse_assignment(text) for text in assignments)
    return Params.from_mapping(values)


def _json_safe(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def cmd_simulate(args) -> int:
    from .model.friction import passivity_warning
    from .solver.member import simulate

    params = _params_from_sets(args.set)
    if args.friction == "lugre" and (warning := passivity_warning(params)):
        print(f"lugre-jax: warning: {warning}", file=sys.stderr)
    result = simulate(
        params,
        t1=args.t1,
        solver=args.solver,
        rtol=args.rtol,
        atol=args.atol,
        friction=args.friction,
    )
    if args.out:
        _write_trajectory_csv(result.trajectory, Path(args.out))
    if args.plot:
        from . import plots

        plots.trajectory(result.trajectory, args.plot, title="lugre-jax simulate")
    if args.json:
        print(json.dumps({k: _json_safe(v) for k, v in result.metrics.items()}))
    else:
        width = max(map(len, result.metrics))
        for key, value in result.metrics.items():
            print(
                f"{key:<{width}}  {value:.6g}"
                if isinstance(value, float)
                else f"{key:<{width}}  {value}"
            )
    return 0


def _write_trajectory_csv(trajectory, path: Path) -> None:
    import pandas as pd

    path.parent.mkdir(parents=True, exist_ok=True)
    columns = ["t", "x", "v", "a", "z", "p2", "F", "Q"]
    pd.DataFrame({k: trajectory[k] for k in columns}).to_csv(
        path, index=False, float_format="%.10g"
    )


def cmd_steady(args) -> int:
    import jax
    import jax.numpy as jnp

    from .model.params import ALL_NAMES, PARAM_NAMES, UNITS
    from .model.steady import elasticities, steady_state

    params = _params_from_sets(args.set)
    state = steady_state(params)
    if not bool(state.converged):
        print("no sliding steady state: the load does not overcome Coulomb friction "
              "((m0 + m)·g <= Fc)")  # fmt: skip
        return 1
    names = ALL_NAMES if args.all else PARAM_NAMES
    exact = elasticities(jax.tree.map(jnp.asarray, params), names)
    values = {"v_plateau": float(state.v), "p2_plateau": float(state.p2),
              "F_plateau": float(state.friction), "z_plateau": float(state.z),
              "elasticities": {k: float(v) for k, v in exact.items()}}  # fmt: skip
    if args.json:
        print(json.dumps(values))
        return 0
    print(f"v_plateau   {values['v_plateau']:.9g} m/s")
    print(f"p2_plateau  {values['p2_plateau']:.9g} Pa")
    print(f"F_plateau   {values['F_plateau']:.9g} N")
    print(f"z_plateau   {values['z_plateau']:.9g} m")
    print("\nelasticity (theta/v)·dv/dtheta, exact (implicit function theorem):")
    print(f"{'param':<8} {'value':>12} {'unit':<16} {'elasticity':>12}")
    for name in names:
        value = float(getattr(params, name))
        print(f"{name:<8} {value:>12.6g} {UNITS[name]:<16} {values['elasticities'][name]:>12.6f}")
    return 0


def cmd_report(args) -> int:
    from .studies.report import write_report

    try:
        path = write_report(args.dir)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path}")
    return 0


def cmd_design(args) -> int:
    from .studies.design import load_design, run_design

    result = run_design(load_design(args.config), args.out)
    fitted = ", ".join(f"{k} = {v:.6g}" for k, v in result["fitted"].items())
    print(f"{result['kind']}: {fitted}; status {result['status']}, "
          f"{result['iterations']} iterations; wrote {args.out}/design.json")  # fmt: skip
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
    print(f"wrote {args.out}/bench.json, bench.md and plots ({len(result['rows'])} solver rows)")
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
    from .sweep import load_config, run_sweep

    overrides = {}
    if args.workers is not None:
        overrides["execution.workers"] = args.workers
    if args.chunk_size is not None:
        overrides["execution.chunk_size"] = args.chunk_size
    config = load_config(args.config, overrides)
    executor = None
    if args.scheduler is not None:
        from .sweep import members
        from .sweep.executors import make_executor
        from .sweep.store import SweepStore

        # Check the config and DIR before reaching out to a cluster.
        SweepStore(args.out).check(config.sha256(), len(members(config)), resume=args.resume)
        executor = make_executor(0, scheduler=args.scheduler)
    try:
        result = run_sweep(config, args.out, resume=args.resume, executor=executor,
                           progress=not args.no_progress, plots=not args.no_plots)  # fmt: skip
    finally:
        if executor is not None:
            executor.close()
    run = result.run
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(run["status_counts"].items()))
    if run["solved_this_run"]:
        speed = f"{run['members_per_second']:.0f} members/s solving"
    else:
        speed = "all members were already solved"
    print(f"{run['members']} members in {run['wall_seconds']:.1f} s ({speed}); status: {counts}")
    print(f"wrote {result.store.results_path}, {result.store.run_path}, {result.store.plots_dir}/")
    return 0


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too; keep it short)
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="lugre-jax", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    sim = sub.add_parser("simulate", help="simulate one member and print its metrics")
    sim.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override a parameter (repeatable), e.g. --set m=90",
    )
    sim.add_argument("--t1", type=_positive_float, default=2.0, help="end time [s] (default 2)")
    sim.add_argument(
        "--solver",
        default="Kvaerno5",  # settings.SOLVER_NAMES (no import here)
        choices=["FusedKvaerno3", "Kvaerno3", "Kvaerno4", "Kvaerno5"],
    )
    sim.add_argument("--rtol", type=_positive_float, default=1e-6)
    sim.add_argument("--atol", type=_positive_float, default=1e-6)
    sim.add_argument(
        "--friction",
        default="lugre",
        choices=["lugre", "coulomb", "stribeck", "dahl"],
        help="friction model",
    )
    sim.add_argument("--out", metavar="FILE.csv", help="write the trajectory t,x,v,a,z,p2,F,Q")
    sim.add_argument("--plot", metavar="FILE.png", help="plot the trajectory")
    sim.add_argument("--json", action="store_true", help="print the metrics as one JSON object")
    sim.set_defaults(func=cmd_simulate)

    sw = sub.add_parser("sweep", help="run every member of a sweep config (TOML)")
    sw.add_argument("config", metavar="CONFIG.toml")
    sw.add_argument("--out", required=True, metavar="DIR", help="output directory")
    sw.add_argument("--resume", action="store_true", help="continue an interrupted sweep in DIR")
    sw.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="processes solving chunks, this one included (0: this one alone); "
        "overrides [execution] workers",
    )
    sw.add_argument("--chunk-size", type=int, metavar="K", help="members per compiled batch")
    sw.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="run chunks on a Dask cluster: tcp://HOST:8786, or local:N to start "
        "N local worker processes",
    )
    sw.add_argument("--no-progress", action="store_true", help="no progress bar")
    sw.add_argument("--no-plots", action="store_true", help="skip DIR/plots/")
    sw.set_defaults(func=cmd_sweep)

    st = sub.add_parser("steady", help="exact plateau and its elasticities to every parameter")
    st.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    st.add_argument("--all", action="store_true", help="include the regularization constants")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_steady)

    rp = sub.add_parser("report", help="tables and charts of a finished sweep (DIR/report/)")
    rp.add_argument("dir", metavar="DIR")
    rp.set_defaults(func=cmd_report)

    de = sub.add_parser("design", help="calibration or target design through the solver")
    de.add_argument("config", metavar="CONFIG.toml")
    de.add_argument("--out", required=True, metavar="DIR")
    de.set_defaults(func=cmd_design)

    cl = sub.add_parser("classic", help="the classic LuGre experiments (Canudas de Wit 1995)")
    cl.add_argument("name", choices=["stick-slip", "presliding", "lag", "breakaway"])
    cl.add_argument("--out", default="results/classic", metavar="DIR")
    cl.set_defaults(func=cmd_classic)

    cm = sub.add_parser("compare", help="the cylinder with each friction model")
    cm.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    cm.add_argument("--out", default="results/compare", metavar="DIR")
    cm.set_defaults(func=cmd_compare)

    be = sub.add_parser("bench", help="the project against its peers, same members, one run")
    be.add_argument("--quick", action="store_true", help="a smoke test: few members, 1 repeat")
    be.add_argument("--out", default="results/bench", metavar="DIR")
    be.add_argument("--readme", metavar="FILE", help="regenerate FILE's bench table "
                    "(between <!-- bench:begin --> and <!-- bench:end -->)")  # fmt: skip
    be.add_argument("--only", action="append", choices=["solvers", "scaling", "startup"],
                    help="run only this section (repeatable)")  # fmt: skip
    be.add_argument("--render", action="store_true",
                    help="no run: rewrite bench.md, plots (and --readme) "
                         "from DIR/bench.json")  # fmt: skip
    be.set_defaults(func=cmd_bench)

    rep = sub.add_parser("reproduce", help="reproduce the paper's figures and tables")
    rep.add_argument("--out", default="results/paper", metavar="DIR")
    rep.set_defaults(func=cmd_reproduce)
    return parser


def _usage_errors() -> tuple[type[BaseException], ...]:
    """Errors reported as one line with exit code 2 (imported only when one is raised)."""
    from .model.params import ParameterError
    from .sweep.dask_executor import SchedulerError
    from .sweep.store import StoreError

    return (UsageError, ParameterError, ValueError, StoreError, SchedulerError)


def _interrupted():
    from .sweep.engine import SweepInterrupted

    return SweepInterrupted


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        if args.command in _SOLVER_ENVIRONMENT and "jax" not in sys.modules:
            # The environment of a sweep's workers (`worker_environment`), here too: this
            # process is one of them, and under the same XLA flags it shares their
            # entries in the persistent compilation cache.
            from .sweep.executors import worker_environment

            os.environ.update(worker_environment())
        from .runtime import configure

        configure()
        return args.func(args)
    except _usage_errors() as exc:
        print(f"lugre-jax: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except _interrupted() as exc:
        print(f"lugre-jax: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("lugre-jax: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
