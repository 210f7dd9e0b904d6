"""The commands that read a finished sweep: `report`, `compare-sweeps` and `export`."""

from __future__ import annotations

import time

from ..errors import UsageError
from . import arguments


def add(sub) -> None:
    rp = sub.add_parser("report", help="tables and charts of a finished sweep (DIR/report/)",
                        description="Tables and charts of the finished sweep in DIR, into "
                        "DIR/report/ (report.md, PNGs, CSVs; replaced each time): where the "
                        "members ended, each metric asked for, the sensitivities as a tornado "
                        "in the metric's unit, the uncertainty summary and Sobol indices. "
                        "Every statistic is over the members with a value.")  # fmt: skip
    rp.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")
    rp.set_defaults(func=run_report)

    cs = sub.add_parser("compare-sweeps", help="two finished sweeps side by side",
                        description="Compare two finished sweeps of the same varied "
                        "parameters: each shared metric's distributions overlaid, the shift "
                        "(B - A) of its median and quantiles with 95 % intervals, the "
                        "elasticities side by side.")  # fmt: skip
    cs.add_argument("dir_a", metavar="DIR_A", help="sweep A (the reference)")
    cs.add_argument("dir_b", metavar="DIR_B", help="sweep B")
    arguments.add_out(cs, help="where compare.md, compare.csv and distributions.png go")
    cs.set_defaults(func=run_compare_sweeps)

    ex = sub.add_parser("export", help="a finished sweep's table as CSV, units in the header",
                        description="Write the whole results table of the finished sweep in "
                        "DIR as CSV, each header cell 'name [unit]' (SI: pressures in Pa, as "
                        "the parquet table).")  # fmt: skip
    ex.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")
    ex.add_argument("--csv", required=True, metavar="FILE", help="the CSV to write")
    ex.set_defaults(func=run_export)


def run_report(args) -> int:
    from ..studies.report import write_report
    from ..sweep.store import SweepStore

    if damaged := SweepStore(args.dir).unreadable_table():  # named here, not by pyarrow
        path, reason = damaged
        raise UsageError(f"{path}: {reason}; `lugre-jax sweep CONFIG --out {args.dir} "
                         "--resume` assembles the table again from its parts")  # fmt: skip
    started = time.time()
    try:
        path = write_report(args.dir)
    except FileNotFoundError as exc:
        raise UsageError(str(exc)) from None
    written = sorted(f.name for f in path.parent.iterdir() if f.stat().st_mtime >= started - 1)
    print(f"wrote {path.parent}/: " + ", ".join(written))
    return 0


def run_compare_sweeps(args) -> int:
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


def run_export(args) -> int:
    from ..sweep.results import NotASweep, export_csv

    try:
        path = export_csv(args.dir, args.csv)
    except NotASweep as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path}")
    return 0
