"""Simulate the cylinder with each friction model (lugre, coulomb, stribeck, dahl) and
overlay them: compare.md and figures in DIR."""

from __future__ import annotations

from . import arguments


def add(sub) -> None:
    cm = arguments.command(sub, "compare", "the cylinder with each friction model, overlaid",
                           __doc__, run)  # fmt: skip
    arguments.add_params(cm)
    arguments.add_out(cm, "results/compare")


def run(args) -> int:
    from ..experiments.compare import compare

    table = compare(args.out, arguments.params_from(args.set))
    print(table.to_string(index=False))
    print(f"wrote {args.out}/compare.md")
    return 0
