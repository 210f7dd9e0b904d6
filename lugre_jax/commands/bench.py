"""Benchmark whole processes against SUNDIALS CVODES on the same members (about 15
minutes; --quick: a smoke test): bench.json, bench.md and plots in DIR
(docs/performance.md)."""

from __future__ import annotations

from pathlib import Path

from ..errors import UsageError
from . import arguments

SECTIONS = ("endtoend", "startup", "solvers")  # bench.SECTIONS, without importing it


def add(sub) -> None:
    be = arguments.command(sub, "bench", "this project against CVODES, same members, one run",
                           __doc__, run)  # fmt: skip
    be.add_argument("--quick", action="store_true", help="a smoke test: few members, 1 repeat")
    arguments.add_out(be, "results/bench")
    be.add_argument("--readme", metavar="FILE", help="regenerate FILE's bench table "
                    "(between <!-- bench:begin --> and <!-- bench:end -->)")  # fmt: skip
    be.add_argument("--only", action="append", choices=SECTIONS,
                    help="run only this section (repeatable)")
    be.add_argument("--render", action="store_true",
                    help="no run: rewrite bench.md, plots (and --readme) from DIR/bench.json")


def run(args) -> int:
    from .. import bench

    if args.render:
        try:
            bench.render(args.out, args.readme)
        except FileNotFoundError as exc:
            raise UsageError(f"nothing to render: {exc}") from None
        print(f"wrote {args.out}/bench.md and plots" + (f", {args.readme}" if args.readme else ""))
        return 0
    if args.readme is not None and not Path(args.readme).is_file():
        raise UsageError(f"{args.readme}: no such file")  # before the long run, not after
    try:
        import casadi  # noqa: F401
    except ImportError:
        raise UsageError("bench needs the CVODES peer: pip install -e '.[bench]'") from None
    sections = tuple(args.only) if args.only else None
    result = bench.run_bench(args.out, quick=args.quick, readme=args.readme, sections=sections)
    print(f"wrote {args.out}/bench.json, bench.md and plots ({', '.join(result['sections'])})")
    return 0
