"""Peak memory of whole `lugre-jax sweep` processes against the size of the sweep.

    .venv/bin/python -m benchmarks.memory [--sizes 10000 100000 1000000] [--t1 0.05]
        [--out results/bench/memory.json] [--quick] [--trajectories 301]

Per size N: a config of N four-parameter members (`lugre_jax.bench.members.write_config`,
t1 = 0.05 s by default, so that the solve is cheap: what is measured is what the processes
hold), run as `lugre-jax sweep CONFIG --out DIR --no-plots --no-progress` (the default
local pool of 2 worker processes) into a fresh output directory. `--quick`: 2,000 and
20,000 members. `--trajectories G`: each size twice, plain and with every member's
trajectory saved (`[output]`: G grid times over [0, t1], x, v, p2 and F), and the ratios
of the peaks (the target: each process within 1.2× of the plain sweep's).

How: every 20 ms this script reads `VmHWM` from /proc/PID/status of the coordinator (the
`lugre-jax sweep` process) and of every process descended from it (its worker processes,
found by their parent pid in /proc/*/stat). VmHWM is the kernel's high-water mark of a
process's resident set over its lifetime, so a sample need not catch a process at its
peak, only alive after it: the last value seen is the process's peak (unless it grew in
the last 20 ms of its life). As a cross-check the coordinator is reaped with `os.wait4`,
whose `ru_maxrss` is the kernel's peak of the largest single process among the coordinator
and the workers it reaped (it agrees with the samples to a fraction of a MB: the kernel's
RSS counters are approximate).

Printed and written: the coordinator's peak, also as it stood when its workers had exited
(the solve done, before the results table is assembled), each worker's, and the sum of the
peaks (an upper bound on what the processes held at once, since they need not peak
together), with run.json's members/s and seconds. Flat means the same numbers for every N.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lugre_jax.bench.members import output_text, write_config
from lugre_jax.sweep.provenance import cpu_model

SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (2_000, 20_000)
INTERVAL = 0.02  # s between samples
LUGRE_JAX = str(Path(sys.executable).with_name("lugre-jax"))


def high_water_kb(pid: int) -> int | None:
    """VmHWM of `pid` in kB (None: gone, or a zombie without memory)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return None


def descendants(root: int) -> set[int]:
    """The pids of every living process descended from `root`."""
    from lugre_jax.execution.processes import parent_pid

    parents = {int(e.name): parent_pid(int(e.name))
               for e in Path("/proc").iterdir() if e.name.isdigit()}  # fmt: skip
    found, frontier = set(), {root}
    while frontier:
        frontier = {pid for pid, parent in parents.items() if parent in frontier} - found
        found |= frontier
    return found


def measure(n: int, t1: float, root: Path, trajectories: int = 0) -> dict:
    """One sweep of `n` members: peaks (MB) per process, and run.json's figures;
    `trajectories`: every member's saved on that many grid times."""
    config = write_config(root, n, t1=t1)
    if trajectories:
        config.write_text(config.read_text() + output_text(t1, trajectories, "all"))
    out = root / f"out-{n}-{trajectories}"
    command = [LUGRE_JAX, "sweep", str(config), "--out", str(out), "--no-plots",
               "--no-progress"]  # fmt: skip
    log = (root / f"sweep-{n}.log").open("w")
    start = time.perf_counter()
    proc = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    peaks: dict[int, int] = {}
    solve_kb = None  # the coordinator's peak when its workers have gone (before assembly)
    while True:
        children = descendants(proc.pid)
        for pid in {proc.pid} | children:
            kb = high_water_kb(pid)
            if kb is not None:
                peaks[pid] = max(peaks.get(pid, 0), kb)
        if solve_kb is None and not children and len(peaks) > 1:
            solve_kb = peaks.get(proc.pid)
        done, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if done:
            proc.returncode = os.waitstatus_to_exitcode(status)
            break
        time.sleep(INTERVAL)
    wall = time.perf_counter() - start
    log.close()
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed; see {log.name}")
    run = json.loads((out / "run.json").read_text())
    coordinator = peaks.pop(proc.pid, 0) / 1024
    workers = sorted(kb / 1024 for kb in peaks.values())
    return {"members": n, "trajectories": trajectories, "coordinator_mb": coordinator,
            "coordinator_until_workers_end_mb": (solve_kb or 0) / 1024, "workers_mb": workers,
            "sum_mb": coordinator + sum(workers),
            "largest_process_mb_wait4": usage.ru_maxrss / 1024, "wall_s": wall,
            "members_per_s": run["members_per_second"], "seconds": run["seconds"],
            "results": Path(run["results"]).name}  # fmt: skip


def print_table(rows: list[dict]) -> None:
    header = ("members", "saved", "coordinator MB", "(at solve end)", "workers MB", "sum MB",
              "wait4 max MB", "members/s", "wall s", "results")  # fmt: skip
    lines = [header] + [(f"{r['members']:,}", f"{r['trajectories'] or '-'}",
                         f"{r['coordinator_mb']:.0f}",
                         f"{r['coordinator_until_workers_end_mb']:.0f}",
                         " + ".join(f"{w:.0f}" for w in r["workers_mb"]), f"{r['sum_mb']:.0f}",
                         f"{r['largest_process_mb_wait4']:.0f}", f"{r['members_per_s']:.0f}",
                         f"{r['wall_s']:.1f}", r["results"]) for r in rows]  # fmt: skip
    widths = [max(len(line[i]) for line in lines) for i in range(len(header))]
    print()
    for line in lines:
        print("  ".join(cell.rjust(w) for cell, w in zip(line, widths, strict=True)))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--sizes", type=int, nargs="+", default=SIZES)
    parser.add_argument("--t1", type=float, default=0.05)
    parser.add_argument("--quick", action="store_true", help="2,000 and 20,000 members")
    parser.add_argument("--out", metavar="FILE.json", help="write the rows as JSON")
    parser.add_argument("--trajectories", type=int, default=0, metavar="G",
                        help="also save every member's trajectory on G grid times")
    args = parser.parse_args(argv)
    sizes = QUICK_SIZES if args.quick else args.sizes
    rows = []
    with tempfile.TemporaryDirectory(prefix="lugre-memory-") as tmp:
        for n in sizes:
            for saved in (0, args.trajectories) if args.trajectories else (0,):
                rows.append(measure(n, args.t1, Path(tmp), saved))
                print(json.dumps(rows[-1]), flush=True)
    print_table(rows)
    pairs = zip(rows[::2], rows[1::2], strict=True) if args.trajectories else ()
    for plain, saved in pairs:
        workers = [s / p for s, p in zip(saved["workers_mb"], plain["workers_mb"], strict=False)]
        print(f"{plain['members']:,} members, {args.trajectories} times saved: coordinator "
              f"{saved['coordinator_mb'] / plain['coordinator_mb']:.2f}× plain, workers "
              + ", ".join(f"{w:.2f}×" for w in workers))  # fmt: skip
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        result = {"t1": args.t1, "trajectories": args.trajectories, "rows": rows,
                  "cpu": cpu_model(), "cpus": os.cpu_count(), "load_average": os.getloadavg()}
        out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
