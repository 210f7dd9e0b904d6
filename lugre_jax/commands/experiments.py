"""The experiments: `classic` (Canudas de Wit 1995), `compare` (each friction model) and
`reproduce` (the paper's figures and tables)."""

from __future__ import annotations

import json

from . import arguments


def add(sub) -> None:
    cl = sub.add_parser("classic", help="the classic LuGre experiments (Canudas de Wit 1995)",
                        description="Run one of the classic LuGre experiments (Canudas de Wit "
                        "et al. 1995) and write its CSV and figure into DIR "
                        "(docs/friction.md).")  # fmt: skip
    cl.add_argument("name", choices=["stick-slip", "presliding", "lag", "breakaway"])
    arguments.add_out(cl, "results/classic")
    cl.set_defaults(func=run_classic)

    cm = sub.add_parser("compare", help="the cylinder with each friction model, overlaid",
                        description="Simulate the cylinder with each friction model (lugre, "
                        "coulomb, stribeck, dahl) and overlay them: compare.md and figures "
                        "in DIR.")  # fmt: skip
    arguments.add_params(cm)
    arguments.add_out(cm, "results/compare")
    cm.set_defaults(func=run_compare)

    rep = sub.add_parser("reproduce", help="the paper's figures and tables, and where they differ",
                         description="Redraw the paper's figures and its Table 1 plateau, "
                         "and state where the paper disagrees with itself "
                         "(docs/model.md).")  # fmt: skip
    arguments.add_out(rep, "results/paper")
    rep.set_defaults(func=run_reproduce)


def run_classic(args) -> int:
    from ..experiments import classic

    summary = classic.run(args.name, args.out)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list | dict)},
                     default=str))  # fmt: skip
    print(f"wrote {args.out}/{args.name}.csv and {args.name}.png")
    return 0


def run_compare(args) -> int:
    from ..experiments.compare import compare

    table = compare(args.out, arguments.params_from(args.set))
    print(table.to_string(index=False))
    print(f"wrote {args.out}/compare.md")
    return 0


def run_reproduce(args) -> int:
    from ..experiments.reproduce import reproduce

    summary = reproduce(args.out)
    plateau = 1e3 * summary["table1_steady_plateau_m_per_s"]
    print(
        f"wrote {args.out}: plateau (Table 1) {plateau:.3f} mm/s, paper 61 mm/s; "
        f"C for 61 mm/s = {summary['C_for_reported_plateau']:.4g}"
    )
    return 0
