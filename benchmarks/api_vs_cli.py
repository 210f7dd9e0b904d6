"""The Python API against the CLI: one member, each a whole fresh process; and a sweep
from a notebook's process, whose pool stays warm, against whole CLI and CVODES processes.

    .venv/bin/python -m benchmarks.api_vs_cli [--rounds 3] [--out FILE.json] [--quick]
        [--only simulate|sweep] [--members 1000]

`simulate`: `api` is the README's snippet (`runtime.configure()`, then
`lj.simulate(lj.Params(m=90.0), t1=2.0)`) as a script; `cli`: `lugre-jax simulate --set
m=90 --json`. One warm-up of each first (so both find the solve exported and compiled in
the cache, as after any first run), then alternating rounds, start to exit; medians, and
their ratio api ÷ cli. The process environment is this one's (no solver variables set
beforehand): what the API does by itself is measured.

`sweep`: a plain sweep of `--members` members (`lugre_jax.bench.members`, the end-to-end
benchmark's). One process calls `lj.run_sweep(CONFIG)` (defaults: no plots, a temporary
directory) `rounds + 1` times, each whole call timed: the first starts the pool, the others
find it warm. Against it, whole processes of `lugre-jax sweep CONFIG --out DIR
--no-progress` (plots on, as a user runs it) and of the CVODES peer on 2 processes
(`python -m lugre_jax.peers.cvodes_sweep CONFIG --out DIR --processes 2`), alternating
after a warm-up of each, then the notebook's process; medians, the ratios to the warm
call, and the load average before and after (a loaded machine's figures are not a quiet
one's). `--quick`: one round, 64 members.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


# A notebook's process: `rounds + 1` sweeps of one config, each whole call timed.
NOTEBOOK = """
import json, sys, time
import lugre_jax as lj
calls = []
for _ in range(int(sys.argv[2])):
    start = time.perf_counter()
    sweep = lj.run_sweep(sys.argv[1], progress=False)
    calls.append({"seconds": time.perf_counter() - start, "parts": sweep.run["seconds"],
                  "reused": sweep.run["executor"]["reused"]})
print(json.dumps(calls))
"""


def simulate_rows(rounds: int) -> dict:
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
    return result


def sweep_rows(rounds: int, members: int) -> dict:
    from lugre_jax.bench.members import write_config

    root = Path(tempfile.mkdtemp(prefix="api-vs-cli-"))
    config = write_config(root, members)

    def out() -> str:
        return str(Path(tempfile.mkdtemp(dir=root)) / "out")

    commands = {
        "cli": lambda: [sys.executable, "-c", CLI, "sweep", str(config), "--out", out(),
                        "--no-progress"],
        "cvodes": lambda: [sys.executable, "-m", "lugre_jax.peers.cvodes_sweep", str(config),
                           "--out", out(), "--processes", "2"],
    }  # fmt: skip
    load = [os.getloadavg()]
    for command in commands.values():  # warm-up: the solve compiled and exported
        _seconds(command())
    times: dict[str, list[float]] = {name: [] for name in commands}
    for _ in range(rounds):
        for name, command in commands.items():
            times[name].append(_seconds(command()))
    done = subprocess.run([sys.executable, "-c", NOTEBOOK, str(config), str(rounds + 1)],
                          check=True, env=_environment(), capture_output=True, text=True)
    calls = json.loads(done.stdout)
    load.append(os.getloadavg())
    shutil.rmtree(root, ignore_errors=True)
    medians = {name: statistics.median(t) for name, t in times.items()}
    medians["api_first"] = calls[0]["seconds"]
    medians["api_warm"] = statistics.median(c["seconds"] for c in calls[1:])
    result = {"members": members, "seconds": times, "api_calls": calls,
              "median_seconds": medians, "load_average": load,
              "cvodes_over_api_warm": medians["cvodes"] / medians["api_warm"],
              "cli_over_api_warm": medians["cli"] / medians["api_warm"]}  # fmt: skip
    print(f"{members} members: run_sweep first call {medians['api_first']:.2f} s, warm "
          f"{medians['api_warm']:.2f} s; cli {medians['cli']:.2f} s, cvodes "
          f"{medians['cvodes']:.2f} s (whole processes, medians of {rounds}): cvodes ÷ warm "
          f"= {result['cvodes_over_api_warm']:.2f}, cli ÷ warm = "
          f"{result['cli_over_api_warm']:.2f}; load average {load[0][0]:.2f} → "
          f"{load[1][0]:.2f}")  # fmt: skip
    return result


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", metavar="FILE.json")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", choices=("simulate", "sweep"))
    parser.add_argument("--members", type=int, default=1000)
    args = parser.parse_args(argv)
    rounds = 1 if args.quick else args.rounds
    result = {}
    if args.only in (None, "simulate"):
        result = simulate_rows(rounds)  # its keys at the top, as before
    if args.only in (None, "sweep"):
        result["sweep"] = sweep_rows(rounds, 64 if args.quick else args.members)
    if args.out:
        with open(args.out, "w") as handle:
            json.dump(result, handle, indent=2)
    return result


if __name__ == "__main__":
    main()
