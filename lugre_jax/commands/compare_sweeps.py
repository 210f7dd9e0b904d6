"""Compare two finished sweeps of the same varied parameters: each shared metric's
distributions overlaid, the shift (B - A) of its median and quantiles with 95 %
intervals, the elasticities side by side."""

from __future__ import annotations

from ..errors import UsageError
from . import arguments


def add(sub) -> None:
    cs = arguments.command(sub, "compare-sweeps", "two finished sweeps side by side", __doc__,
                           run)  # fmt: skip
    cs.add_argument("dir_a", metavar="DIR_A", help="sweep A (the reference)")
    cs.add_argument("dir_b", metavar="DIR_B", help="sweep B")
    arguments.add_out(cs, help="where compare.md, compare.csv and distributions.png go")


def run(args) -> int:
    from ..studies.compare_sweeps import compare_sweeps
    from ..sweep.results import NotASweep

    try:
        path = compare_sweeps(args.dir_a, args.dir_b, args.out)
    except NotASweep as exc:
        raise UsageError(str(exc)) from None
    written = sorted(f.name for f in path.parent.iterdir()
                     if f.name in ("compare.md", "compare.csv", "elasticities.csv",
                                   "distributions.png"))  # fmt: skip
    print(f"wrote {path.parent}/: " + ", ".join(written))
    return 0
