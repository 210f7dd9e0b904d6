"""The Python API against the CLI for the same member, each a whole fresh process.

    .venv/bin/python -m benchmarks.api_vs_cli [--rounds 3] [--out FILE.json] [--quick]

`api`: the README's snippet (`runtime.configure()`, then `lj.simulate(lj.Params(m=90.0),
t1=2.0)`) as a script; `cli`: `lugre-jax simulate --set m=90 --json`. One warm-up of
each first (so both find the solve exported and compiled in the cache, as after any
first run), then alternating rounds, start to exit; medians, and their ratio api ÷ cli.
The process environment is this one's (no solver variables set beforehand): what the
API does by itself is measured. `--quick`: one round.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

SNIPPET = """
from lugre_jax import runtime; runtime.configure()
import lugre_jax as lj
result = lj.simulate(lj.Params(m=90.0), t1=2.0)
result.metrics["v_plateau"], result.metrics["status"]
"""
CLI = "import sys; from lugre_jax.cli import run; sys.argv[0] = 'lugre-jax'; run()"
COMMANDS = {
    "api": [sys.executable, "-c", SNIPPET],
    "cli": [sys.executable, "-c", CLI, "simulate", "--set", "m=90", "--json"],
}


def _environment() -> dict[str, str]:
    env = dict(os.environ)
    for name in ("EQX_ON_ERROR", "XLA_FLAGS"):  # as a user's shell has them: unset
        env.pop(name, None)
    return env


def _seconds(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, env=_environment(), stdout=subprocess.DEVNULL)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", metavar="FILE.json")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args(argv)
    rounds = 1 if args.quick else args.rounds
    for command in COMMANDS.values():  # warm-up: the cache as after a first run
        _seconds(command)
    times: dict[str, list[float]] = {name: [] for name in COMMANDS}
    for _ in range(rounds):
        for name, command in COMMANDS.items():
            times[name].append(_seconds(command))
    medians = {name: statistics.median(t) for name, t in times.items()}
    result = {"seconds": times, "median_seconds": medians,
              "api_over_cli": medians["api"] / medians["cli"]}  # fmt: skip
    print(f"api {medians['api']:.2f} s, cli {medians['cli']:.2f} s (medians of {rounds}): "
          f"api ÷ cli = {result['api_over_cli']:.2f}")  # fmt: skip
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(result, handle, indent=2)
    return result


if __name__ == "__main__":
    main()
