"""The exact steady state (a root find, no ODE), its linear stability at x = 0 (eigenvalues,
stability margin, judder frequency, damping ratio), and the elasticities of the plateau
velocity and of the stability to every parameter."""

from __future__ import annotations

import math

from . import arguments


def add(sub) -> None:
    st = arguments.command(sub, "steady", "the exact plateau and its elasticities", __doc__, run)
    arguments.add_params(st)
    st.add_argument("--all", action="store_true", help="include the regularization constants")
    arguments.add_friction(st, "; coulomb and stribeck have no z_plateau")
    st.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..model.names import (
        ALL_NAMES,
        DEFAULTS,
        PARAM_NAMES,
        UNITS,
        ParameterError,
        parse_assignment,
        physical_problems,
    )  # fmt: skip
    from ..model.steady import steady_summary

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
        arguments.print_json(out)
        return 0
    print(f"v_plateau   {out['v_plateau']:.9g} m/s")
    print(f"p2_plateau  {out['p2_plateau']:.9g} Pa")
    print(f"F_plateau   {out['F_plateau']:.9g} N")
    if math.isnan(out["z_plateau"]):
        print(f"z_plateau   - ({args.friction} friction has no bristle state)")
    else:
        print(f"z_plateau   {out['z_plateau']:.9g} m")
    print(f"\nlinear stability at x = 0: {'stable' if out['stable'] else 'unstable (judder)'}")
    print("eigenvalues " + ", ".join(f"{re:.6g}{im:+.6g}j" for re, im in out["eigenvalues"]))
    print(f"stability_margin  {out['stability_margin']:.9g} 1/s")
    print(f"judder_frequency  {out['judder_frequency']:.9g} Hz")
    print(f"damping_ratio     {out['damping_ratio']:.9g}")
    print("\nelasticities (theta/y)·dy/dtheta, exact (implicit function theorem):")
    stability = out["stability_elasticities"]
    print(f"{'param':<8} {'value':>12} {'unit':<16} {'v_plateau':>12} "
          + " ".join(f"{k:>16}" for k in stability))  # fmt: skip
    for name in names:
        print(f"{name:<8} {values[name]:>12.6g} {UNITS[name]:<16} "
              f"{out['elasticities'][name]:>12.6f} "
              + " ".join(f"{e[name]:>16.6f}" for e in stability.values()))  # fmt: skip
    return 0
