"""lugre-jax: simulate a hydraulic cylinder with LuGre friction, one member or sweeps of
thousands, with sensitivities of every output to every parameter.

Each command imports only what it needs, so `--help` and bad input answer at once.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from . import __version__
from .commands import (
    bench,
    cache,
    classic,
    compare,
    compare_sweeps,
    design,
    export,
    report,
    reproduce,
    simulate,
    steady,
    worker,
)
from .commands import sweep as sweep_command
from .commands.arguments import FLAGS, Parser
from .errors import UsageError

EXIT_USAGE = 2
EXIT_FAILED = 1
# Commands that solve in this process: equinox's runtime checks become NaN (each member
# reports its own status) and traces can be exported for the next process (`compiled.py`);
# equinox reads EQX_ON_ERROR once, at import, so it is set before anything imports it.
_SOLVER_ENVIRONMENT = {"simulate", "steady", "sweep", "bench", "design", "reproduce",
                       "compare", "classic", "report"}  # fmt: skip
# Commands that do not solve here, or configure JAX themselves (`sweep`, where it solves).
_NOT_CONFIGURED = {"sweep", "worker", "cache", "export", "compare-sweeps"}
# In the order `--help` lists them.
_COMMANDS = (simulate, sweep_command, steady, report, compare_sweeps, export, design, classic,
             compare, bench, worker, cache, reproduce)  # fmt: skip


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="lugre-jax", description=__doc__.split("\n\n")[0],
                    formatter_class=argparse.RawDescriptionHelpFormatter,
                    epilog="Run 'lugre-jax COMMAND --help' for a command's options.")  # fmt: skip
    parser.add_argument("--version", action="version", version=f"lugre-jax {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser,
                                metavar="COMMAND")  # fmt: skip
    for command in _COMMANDS:
        command.add(sub)
    return parser


def parse(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The command line as a namespace. A command that passes options on to another
    program (`worker`: `dask worker`'s) gets those it does not know as `passed_on`."""
    parser = build_parser()
    args, unknown = parser.parse_known_args(argv)
    if unknown and not getattr(args, "passes_on", False):
        parser.error(f"unrecognized arguments: {' '.join(unknown)}")
    args.passed_on = unknown
    return args


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = parse(argv)
        if args.command in _SOLVER_ENVIRONMENT and "equinox" not in sys.modules:
            from .runtime import worker_environment

            os.environ.update(worker_environment())
        if os.environ.get("LUGRE_JAX_CACHE_MAX"):  # checked once here, used by every process
            from .cache import bound_bytes

            bound_bytes()
        if args.command not in _NOT_CONFIGURED:
            from .runtime import configure

            configure()
        return args.func(args)
    except KeyboardInterrupt:
        print("lugre-jax: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        return _failed(exc)


def _failed(exc: Exception) -> int:
    """Say what went wrong, in the CLI's words (its flags), and return the exit code."""
    from .execution.executors import SweepFailed
    from .sweep.engine import SweepInterrupted
    from .sweep.store import WriteFailed

    if isinstance(exc, SweepInterrupted):
        print(f"lugre-jax: {exc.render(FLAGS)}", file=sys.stderr)
        return 130
    if isinstance(exc, WriteFailed | SweepFailed):
        print(f"lugre-jax: error: {exc}; the finished members are saved: fix it and "
              "run again with --resume", file=sys.stderr)  # fmt: skip
        return EXIT_FAILED
    if isinstance(exc, UsageError):  # the user's mistake: every project exception
        print(f"lugre-jax: error: {exc.render(FLAGS)}", file=sys.stderr)
        return EXIT_USAGE
    # Anything else is a bug, whatever its type (a ValueError too): its traceback.
    import traceback

    traceback.print_exception(exc)
    print(f"lugre-jax: internal error ({type(exc).__name__}): a bug in lugre-jax "
          f"{__version__}, not in your input; please report it with the traceback "
          "above and the command that gave it", file=sys.stderr)  # fmt: skip
    return EXIT_FAILED


def run(argv: Sequence[str] | None = None) -> None:
    """The `lugre-jax` command: `main`, then exit at once. Everything is written by then;
    the interpreter's teardown of the modules loaded (pandas, pyarrow and matplotlib in a
    sweep, JAX in `simulate`) would take another 0.2-0.5 s. `main` has printed a bug's
    traceback by then (exit code 1). Ctrl-C lands only where the program can stop
    (`interrupts`): installed first, before any thread is started."""
    from . import interrupts

    interrupts.install()
    code = main(argv)
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except OSError:  # e.g. a closed pipe: nothing more can be said
        pass
    os._exit(code)


if __name__ == "__main__":
    run()
