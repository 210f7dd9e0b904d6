"""Simulate one member from rest and print its metrics."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from . import arguments


def add(sub) -> None:
    from ..defaults import API
    from ..solver.settings import SOLVER_NAMES

    sim = arguments.command(sub, "simulate", "simulate one member: metrics, trajectory, plot",
                            __doc__, run)  # fmt: skip
    arguments.add_params(sim)
    sim.add_argument("--t1", type=arguments.positive_float, default=API["t1"],
                     help=f"end time [s] (default {API['t1']:g})")
    sim.add_argument("--solver", default=API["solver"], choices=SOLVER_NAMES,
                     help=f"a Kvaerno solver, diffrax's or fused (default {API['solver']})")
    sim.add_argument("--rtol", type=arguments.positive_float, default=API["rtol"],
                     help=f"relative tolerance (default {API['rtol']:g})")
    sim.add_argument("--atol", type=arguments.positive_float, default=API["atol"],
                     help=f"absolute tolerance, on the scaled states (default {API['atol']:g})")
    arguments.add_friction(sim)
    sim.add_argument("--out", metavar="FILE.csv", help="write the trajectory t,x,v,a,z,p2,F,Q "
                     "in SI units: s, m, m/s, m/s^2, m, Pa, N, m^3/s")
    sim.add_argument("--plot", metavar="FILE.png", help="plot the trajectory")
    sim.add_argument("--json", action="store_true", help="print the metrics as one JSON object")


def run(args) -> int:
    from ..model.friction import passivity_warning
    from ..model.names import unit, unit_for_people
    from ..model.params import parse_assignment
    from ..paths import check_output_file
    from ..solver.member import simulate

    params = arguments.params_from(args.set)
    for path, what in ((args.out, "trajectory CSV"), (args.plot, "plot")):
        if path:  # before the solve, not after
            check_output_file(path, what)
    if args.friction == "lugre" and (warning := passivity_warning(params)):
        print(f"lugre-jax: warning: {warning}", file=sys.stderr)
    result = simulate(params, t1=args.t1, solver=args.solver, rtol=args.rtol, atol=args.atol,
                      friction=args.friction)  # fmt: skip
    wrote = []
    if args.out:
        _write_trajectory_csv(result.trajectory, Path(args.out))
        wrote.append(args.out)
    if args.plot:
        from .. import plots

        given = {name: getattr(params, name) for name, _ in map(parse_assignment, args.set)}
        plots.trajectory(result.trajectory, args.plot, title=plots.member_title(
            "lugre-jax simulate", given, result.metrics["status"]))  # fmt: skip
        wrote.append(args.plot)
    for path in wrote:  # on stderr under --json, whose stdout is the one JSON object
        print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    note = _gate_note(result.metrics, args.t1)
    if args.json:  # SI, as every table (pressures in Pa), with a `units` object
        out = {**result.metrics, "units": {k: unit(k) for k in result.metrics}}
        arguments.print_json({**out, **({"note": note} if note else {})})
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
