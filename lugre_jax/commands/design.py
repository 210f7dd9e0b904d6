"""A gradient-based design study through the solver: calibration to measured gate times,
a target plateau, a robust or a Bayesian design (docs/sensitivities.md); writes
DIR/design.json."""

from __future__ import annotations

import sys

from . import arguments


def add(sub) -> None:
    de = arguments.command(sub, "design", "calibrate to measurements, or meet a target plateau",
                           __doc__, run)  # fmt: skip
    de.add_argument("config", metavar="CONFIG.toml", help="the design study's config")
    arguments.add_out(de)
    arguments.add_overrides(de, "design.draws=300")


def run(args) -> int:
    from ..studies.design import load_design, run_design

    overrides = arguments.overrides_from(args.overrides)
    result = run_design(load_design(args.config, overrides), args.out, overrides=overrides)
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
