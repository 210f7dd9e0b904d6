"""Write the whole results table of the finished sweep in DIR as CSV, each header cell
'name [unit]' (SI: pressures in Pa, as the parquet table)."""

from __future__ import annotations

from ..errors import UsageError
from . import arguments


def add(sub) -> None:
    ex = arguments.command(sub, "export", "a finished sweep's table as CSV, units in the header",
                           __doc__, run)  # fmt: skip
    ex.add_argument("dir", metavar="DIR", help="a finished sweep's output directory")
    ex.add_argument("--csv", required=True, metavar="FILE", help="the CSV to write")


def run(args) -> int:
    from ..sweep.results import NotASweep, export_csv

    try:
        path = export_csv(args.dir, args.csv)
    except NotASweep as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path}")
    return 0
