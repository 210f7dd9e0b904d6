"""Start `dask worker` processes set up for lugre-jax sweeps: one thread each, one XLA
thread, equinox's checks as NaN (docs/performance.md). Options this command does not know,
and all after a `--`, are passed on to `dask worker`."""

from __future__ import annotations

import os
import sys

from . import arguments


def add(sub) -> None:
    wk = arguments.command(sub, "worker", "start Dask workers for sweeps (--scheduler ADDRESS)",
                           __doc__, run)  # fmt: skip
    wk.add_argument("scheduler", metavar="ADDRESS",
                    help="the scheduler, tcp://HOST:8786 or tls://HOST:8786")
    wk.add_argument("--nworkers", type=arguments.count, default=1, metavar="N",
                    help="worker processes on this machine (one per core, say; default 1)")
    wk.add_argument("--no-pin", action="store_true",
                    help="leave each worker free to run on any core (default: each "
                    "pinned to a core no other lugre-jax worker here holds, while one "
                    "is free)")  # fmt: skip
    arguments.add_tls(wk, "the workers'")
    wk.set_defaults(passes_on=True)


def run(args) -> int:
    """`dask worker` set up for lugre-jax: one thread, the environment before JAX, a core
    of its own (`dask_preload`). This process becomes it (exec), so signals sent to it
    reach the worker. `args.passed_on`: the options for `dask worker` (`cli.parse`)."""
    from ..execution.dask_local import TLS_FLAGS, interface_toward
    from ..runtime import PIN_VARIABLE, worker_environment

    extra = list(args.passed_on)
    if "--" in extra:  # argparse keeps the separator where options came before it
        extra.remove("--")
    tls = [arg for name, flag in TLS_FLAGS.items()
           if (path := getattr(args, f"tls_{name}")) for arg in (flag, path)]  # fmt: skip
    # Listen on the interface that reaches the scheduler, not on every interface (Dask's
    # default), unless told where.
    told = any(arg.split("=")[0] in ("--host", "--listen-address", "--interface")
               for arg in extra)  # fmt: skip
    host = None if told else interface_toward(args.scheduler)
    command = [sys.executable, "-m", "distributed.cli.dask_worker", args.scheduler,
               "--nthreads", "1", "--nworkers", str(args.nworkers),
               "--preload", "lugre_jax.execution.dask_preload", *tls,
               *(["--host", host] if host else []), *extra]  # fmt: skip
    pin = {PIN_VARIABLE: "0"} if args.no_pin else {}
    from .. import interrupts

    interrupts.before_exec()  # `dask worker` handles its own Ctrl-C
    os.execve(sys.executable, command, {**os.environ, **worker_environment(), **pin})
