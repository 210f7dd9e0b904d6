"""Run one of the classic LuGre experiments (Canudas de Wit et al. 1995) and write its
CSV and figure into DIR (docs/friction.md)."""

from __future__ import annotations

import json

from . import arguments


def add(sub) -> None:
    cl = arguments.command(sub, "classic", "the classic LuGre experiments (Canudas de Wit 1995)",
                           __doc__, run)  # fmt: skip
    cl.add_argument("name", choices=["stick-slip", "presliding", "lag", "breakaway"])
    arguments.add_out(cl, "results/classic")


def run(args) -> int:
    from ..experiments import classic

    summary = classic.run(args.name, args.out)
    print(json.dumps({k: v for k, v in summary.items() if not isinstance(v, list | dict)},
                     default=str))  # fmt: skip
    print(f"wrote {args.out}/{args.name}.csv and {args.name}.png")
    return 0
