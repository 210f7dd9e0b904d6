"""Tables and charts of the finished sweep in DIR, into DIR/report/ (report.md, PNGs,
CSVs; replaced each time): where the members ended, each metric asked for, the
sensitivities as a tornado in the metric's unit, the uncertainty summary and Sobol
indices. Every statistic is over the members with a value."""

from __future__ import annotations

import time

from ..errors import UsageError
from . import arguments


def add(sub) -> None:
    rp = arguments.command(sub, "report", "tables and charts of a finished sweep (DIR/report/)",
                           __doc__, run)  # fmt: skip
    rp.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")


def run(args) -> int:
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
