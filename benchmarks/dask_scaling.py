"""The same sweep through the local worker pool and through Dask, cold and warm.

    .venv/bin/python -m benchmarks.dask_scaling [--members 5000] [--repeats 3] [--t1 1.5]
        [--tasks 2000] [--alternating 5] [--out results/bench/dask_scaling.json] [--quick]

One config (`lugre_jax.bench.members.write_config`: N four-parameter members, t1 = 1.5 s),
run as whole `lugre-jax sweep CONFIG --out DIR --no-plots --no-progress` processes by:

- `pool:2`: the default local worker pool (`--workers 2`);
- `dask:1`, `dask:2`: `--scheduler tcp://127.0.0.1:PORT`, a `dask scheduler` started here
  on loopback with 1 or 2 workers started as users start them (`lugre-jax worker ADDRESS`);
- `local:2`: `--scheduler local:2` (the sweep's own Dask cluster of 2 processes).

Each round runs every runner in turn (so that a change of the machine's load weighs on
all), each first *cold*: a fresh, empty compilation cache (`LUGRE_JAX_CACHE`), for
`dask:N` a fresh cluster on it, so the first sweep traces and compiles; then *warm*: the
same sweep again on that cache (`pool:2`, `local:2`: fresh worker processes that load the
compiled solve; `dask:N`: the same running cluster); and for `dask:N`, *fresh*: a new
cluster of N workers on that warm cache, its first sweep (what a user's new cluster pays
when the machines' caches hold the solve already). Reported, medians over rounds: the
process's wall seconds and members / wall second; from run.json, `members_per_second` (of
the solve), `segment_seconds_median`, `worker_ms_per_member` (`worker_seconds` ÷ members: the
workers' own time per member, which compares executors whose calls differ in size: the
pool's shrinking segments, whose slots carry over, against Dask's equal tasks, each run to
its end) and `seconds` (setup, solve, assemble, total); and `cpu_s`, the CPU seconds (user
and system) of the sweep's process and every process it started and waited for: for
`pool:2` and `local:2` the whole sweep, workers included, which on 2 cores bounds its wall
time from below at `cpu_s` / 2; for `dask:N` the client's process only.

Then *alternating* (`--alternating K`): every runner's warm sweep in turn, K times (the
order rotated each time), on one warm cache; each `dask:N` cluster started once for the
whole phase, its first sweep not counted, so every `dask:N` sweep is a warm cluster's,
beside a pool sweep of the same minute. Reported: medians, and the median over turns of
each runner's ratio to the `pool:2` sweep of the same turn (wall, CPU, worker ms/member),
which a change of the machine's speed between turns does not move. (Each warm sweep of
the rounds above follows a cold one, minutes of compiling, of its own runner only: on
this shared machine those scatter more.)

The scheduler's own cost, on each `dask:N` cluster after its sweeps: `--tasks` no-op tasks
(`abs`) through `Client.map` and one `gather` (seconds per task, amortized), and the round
trip of a single task (`submit(...).result()`, median of 20).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lugre_jax.bench.members import alternate, write_config

DASK = str(Path(sys.executable).with_name("dask"))
LUGRE_JAX = str(Path(sys.executable).with_name("lugre-jax"))
RUNNERS = ("pool:2", "dask:1", "dask:2", "local:2")
START_TIMEOUT = 120  # s, for a scheduler or a worker to come up (a bound on a hang only)
ROUND_TRIPS = 20


class Cluster:
    """A `dask scheduler` and `workers` workers (`lugre-jax worker`) on 127.0.0.1, their
    compilation cache `cache`; every process started here is killed on exit."""

    def __init__(self, root: Path, workers: int, cache: Path):
        self.root, self.procs = root, []
        root.mkdir(parents=True, exist_ok=True)
        # A temporary directory of its own: its workers' cores (`dask_preload.claim_core`)
        # are apart from another cluster's that is up at the same time, as on a machine
        # of its own.
        (root / "tmp").mkdir(exist_ok=True)
        env = dict(os.environ, LUGRE_JAX_CACHE=str(cache), TMPDIR=str(root / "tmp"))
        file = root / "scheduler.json"
        command = [DASK, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                   "--scheduler-file", str(file)]  # fmt: skip
        self._start("scheduler", command, env)
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            with contextlib.suppress(FileNotFoundError, json.JSONDecodeError, KeyError):
                self.address = json.loads(file.read_text())["address"]
                break
            if time.monotonic() > deadline or self.procs[0].poll() is not None:
                self.close()
                raise RuntimeError(f"no scheduler; see {root / 'scheduler.log'}")
            time.sleep(0.1)
        for i in range(workers):
            self._start(f"worker-{i}", [LUGRE_JAX, "worker", self.address, "--", "--name",
                                        f"worker-{i}", "--host", "127.0.0.1", "--no-dashboard",
                                        "--no-nanny", "--death-timeout", "60",
                                        "--local-directory", str(root / f"worker-{i}")],
                        env)  # fmt: skip
        from distributed import Client

        try:
            with Client(self.address, timeout=START_TIMEOUT, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=START_TIMEOUT)
        except Exception:
            self.close()
            raise

    def _start(self, name: str, command: list[str], env: dict) -> None:
        with (self.root / f"{name}.log").open("w") as log:
            self.procs.append(subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                               env=env))  # fmt: skip

    def overhead(self, tasks: int) -> dict:
        """Seconds per no-op task through this cluster's scheduler."""
        from distributed import Client

        with Client(self.address, timeout=START_TIMEOUT, set_as_default=False) as client:
            client.gather(client.map(abs, range(-100, 0), pure=False))  # warm the path
            start = time.perf_counter()
            client.gather(client.map(abs, range(-tasks, 0), pure=False))
            per_task = (time.perf_counter() - start) / tasks
            trips = []
            for i in range(ROUND_TRIPS):
                start = time.perf_counter()
                client.submit(abs, -i, pure=False).result()
                trips.append(time.perf_counter() - start)
        return {"tasks": tasks, "seconds_per_task": per_task,
                "round_trip_s": statistics.median(trips)}  # fmt: skip

    def close(self) -> None:
        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=30)


def sweep(config: Path, out: Path, cache: Path, flags: list[str]) -> dict:
    """One `lugre-jax sweep` process: its wall time and run.json's figures."""
    command = [LUGRE_JAX, "sweep", str(config), "--out", str(out), "--no-plots",
               "--no-progress", *flags]  # fmt: skip
    env = dict(os.environ, LUGRE_JAX_CACHE=str(cache))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed:\n{done.stderr[-3000:]}")
    run = json.loads((out / "run.json").read_text())
    return {"wall_s": wall, "cpu_s": cpu, "members_per_wall_s": run["members"] / wall,
            "members_per_s": run["members_per_second"],
            "segment_seconds_median": run["segment_seconds_median"],
            "worker_ms_per_member": 1e3 * run["worker_seconds"] / run["solved_this_run"],
            "seconds": run["seconds"], "retried_members": run["retried_members"]}  # fmt: skip


def _name(runner: str) -> str:
    """`runner` as a file name."""
    return runner.replace(":", "-")


def _local_flags(runner: str) -> list[str]:
    """The `lugre-jax sweep` flags of a runner that needs no cluster (`pool:N`, `local:N`)."""
    kind, count = runner.split(":")
    return ["--workers", count] if kind == "pool" else ["--scheduler", runner]


def cold_and_warm(runner: str, config: Path, root: Path, tasks: int) -> dict:
    """One round of `runner`: a cold sweep, then a warm one (see the module docstring)."""
    work = Path(tempfile.mkdtemp(dir=root, prefix=_name(runner) + "-"))
    cache = work / "cache"
    kind, count = runner.split(":")
    out = {}
    if kind == "dask":
        cluster = Cluster(work, int(count), cache)
        try:
            for state in ("cold", "warm"):
                out[state] = sweep(config, work / state, cache, ["--scheduler", cluster.address])
            out["scheduler"] = cluster.overhead(tasks)
        finally:
            cluster.close()
        cluster = Cluster(work / "fresh-cluster", int(count), cache)
        try:
            out["fresh"] = sweep(config, work / "fresh", cache, ["--scheduler", cluster.address])
        finally:
            cluster.close()
    else:
        flags = _local_flags(runner)
        for state in ("cold", "warm"):
            out[state] = sweep(config, work / state, cache, flags)
    print(json.dumps({"runner": runner, **out}), flush=True)
    return out


def alternating(runners, config: Path, root: Path, turns: int) -> dict:
    """Warm sweeps of every runner in turn, `turns` times (see the module docstring)."""
    work = Path(tempfile.mkdtemp(dir=root, prefix="alternating-"))
    cache = work / "cache"
    sweep(config, work / "prime", cache, ["--workers", "2"])  # the compile, not counted
    clusters, flags = {}, {}
    try:
        for runner in runners:
            kind, count = runner.split(":")
            if kind == "dask":
                clusters[runner] = cluster = Cluster(work / _name(runner), int(count), cache)
                flags[runner] = ["--scheduler", cluster.address]
                sweep(config, work / f"{_name(runner)}-first", cache,
                      flags[runner])  # its fresh sweep, not counted  # fmt: skip
            else:
                flags[runner] = _local_flags(runner)
        done = {runner: 0 for runner in runners}

        def one(runner: str) -> dict:
            done[runner] += 1
            return sweep(config, work / f"{_name(runner)}-{done[runner]}", cache, flags[runner])

        sweeps = dict(zip(runners, alternate([lambda r=r: one(r) for r in runners], turns,
                                             rotate=True), strict=True))  # fmt: skip
    finally:
        for cluster in clusters.values():
            cluster.close()
    keys = ("wall_s", "cpu_s", "worker_ms_per_member", "members_per_s")
    result = {}
    for runner, runs in sweeps.items():
        result[runner] = {k: statistics.median(r[k] for r in runs) for k in keys}
        if "pool:2" in sweeps:  # CPU: of the whole sweep, not for `dask:N` (its client's)
            compared = ("wall_s", "worker_ms_per_member") + (("cpu_s",) if not runner.startswith(
                "dask") else ())  # fmt: skip
            for k in compared:
                result[runner][f"{k}_vs_pool"] = statistics.median(
                    r[k] / p[k] for r, p in zip(runs, sweeps["pool:2"], strict=True))
        result[runner]["turns"] = runs
    return result


def summary(rounds: list[dict]) -> dict:
    """Medians over rounds of every figure, per state (and of the scheduler's cost)."""
    out = {}
    for state in ("cold", "warm", "fresh", "scheduler"):
        runs = [r[state] for r in rounds if state in r]
        if runs:
            out[state] = {k: (statistics.median(r[k] for r in runs) if k != "seconds" else
                              {p: statistics.median(r[k][p] for r in runs) for p in runs[0][k]})
                          for k in runs[0]}  # fmt: skip
    return out


def print_table(results: dict, members: int, alternated: dict, turns: int) -> None:
    header = ("runner", "cache", "wall s", "CPU s", "members/wall s", "members/s solve",
              "segment s", "worker ms/member", "setup s", "solve s", "total s")  # fmt: skip
    lines = [header]
    for runner, r in results.items():
        for state in ("cold", "warm", "fresh"):
            if state not in r:
                continue
            s = r[state]
            parts = (f"{s['seconds'][k]:.1f}" for k in ("setup", "solve", "total"))
            lines.append((runner, state, f"{s['wall_s']:.1f}", f"{s['cpu_s']:.1f}",
                          f"{s['members_per_wall_s']:.0f}",
                          f"{s['members_per_s']:.0f}", f"{s['segment_seconds_median']:.2f}",
                          f"{s['worker_ms_per_member']:.3f}", *parts))  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    print(f"\n{members:,} members, medians over rounds")
    for line in lines:
        print("  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)))
    if alternated:
        print(f"\nalternating warm sweeps, medians over {turns} turns (ratio: to the pool's "
              "sweep of the same turn)")
        for runner, r in alternated.items():
            cpu = f"{r['cpu_s_vs_pool']:.2f}× CPU, " if "cpu_s_vs_pool" in r else ""
            ratios = (f"  ({r['wall_s_vs_pool']:.2f}× wall, {cpu}"
                      f"{r['worker_ms_per_member_vs_pool']:.2f}× worker ms/member)"
                      if "wall_s_vs_pool" in r else "")  # fmt: skip
            print(f"  {runner:>8}: {r['wall_s']:.2f} s wall, {r['cpu_s']:.2f} CPU s, "
                  f"{r['worker_ms_per_member']:.3f} worker ms/member{ratios}")
    for runner, r in results.items():
        if "scheduler" in r:
            s = r["scheduler"]
            print(f"{runner}: {1e3 * s['seconds_per_task']:.2f} ms per no-op task "
                  f"({int(s['tasks'])} through Client.map), {1e3 * s['round_trip_s']:.1f} ms "
                  "a single task's round trip")  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--members", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3, help="rounds (medians over them)")
    parser.add_argument("--t1", type=float, default=1.5)
    parser.add_argument("--tasks", type=int, default=2000, help="no-op tasks per cluster")
    parser.add_argument("--runners", nargs="+", default=RUNNERS, choices=RUNNERS)
    parser.add_argument("--alternating", type=int, default=5, metavar="K",
                        help="turns of alternating warm sweeps (0: none)")
    parser.add_argument("--quick", action="store_true", help="500 members, 1 round, 2 turns")
    parser.add_argument("--out", metavar="FILE.json", help="write the results as JSON")
    args = parser.parse_args(argv)
    if args.quick:
        args.members, args.repeats, args.tasks, args.alternating = 500, 1, 500, 2
    with tempfile.TemporaryDirectory(prefix="lugre-dask-") as tmp:
        root = Path(tmp)
        config = write_config(root, args.members, t1=args.t1)
        rounds = alternate([lambda r=r: cold_and_warm(r, config, root, args.tasks)
                            for r in args.runners], args.repeats)  # fmt: skip
        alternated = (alternating(list(args.runners), config, root, args.alternating)
                      if args.alternating else {})  # fmt: skip
    results = {r: {**summary(rs), "rounds": rs} for r, rs in zip(args.runners, rounds,
                                                                 strict=True)}  # fmt: skip
    print_table(results, args.members, alternated, args.alternating)
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"members": args.members, "t1": args.t1,
                                   "repeats": args.repeats, "runners": results,
                                   "alternating": alternated,
                                   "load_average": os.getloadavg()}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
