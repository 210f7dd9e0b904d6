"""What saving trajectories costs, as the user waits: whole `lugre-jax sweep` processes.

    .venv/bin/python -m benchmarks.trajectories [--members 5000] [--times 401]
        [--saved 200] [--repeats 3] [--sensitivity] [--out results/bench/trajectories.json]

Three configs of the same members (the four-parameter ranges, t1 = 2 s): plain (no
`[output]`), `--saved` members' trajectories on a grid of `--times` points (x, v, p2, F),
and every member's. Each runs as `lugre-jax sweep CONFIG --out DIR --no-plots
--no-progress` (the default pool of 2 worker processes) into a fresh directory, the three
alternating, `--repeats` rounds after one warm-up round (which compiles and exports each
solve once), medians of the wall times and their ratios to the plain sweep's.
`--sensitivity`: d v_plateau / d(m, C, E, σ0) in all three, and the trajectories'
sensitivities in the two that save them. The issue's targets: ≤ 1.15× (200 saved) and
≤ 1.5× (all saved), 5,000 members on a 401-point grid.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from lugre_jax.bench.members import config_text, output_text
from lugre_jax.sweep.provenance import cpu_model

LUGRE_JAX = str(Path(sys.executable).with_name("lugre-jax"))
T1 = 2.0


def configs(root: Path, members: int, times: int, saved: int, sensitivity: bool) -> dict:
    base = config_text(members, sensitivity=sensitivity, t1=T1)
    texts = {"plain": base,
             f"saved_{saved}": base + output_text(T1, times, saved, sensitivity),
             "saved_all": base + output_text(T1, times, "all", sensitivity)}  # fmt: skip
    paths = {}
    for name, text in texts.items():
        paths[name] = root / f"{name}.toml"
        paths[name].write_text(text)
    return paths


def run(config: Path, out: Path) -> dict:
    start = time.perf_counter()
    command = [LUGRE_JAX, "sweep", str(config), "--out", str(out), "--no-plots",
               "--no-progress", "--replace"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{config.name}: {done.stderr}")
    info = json.loads((out / "run.json").read_text())
    return {"wall_s": wall, "solve_s": info["seconds"]["solve"],
            "status_counts": info["status_counts"]}  # fmt: skip


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, default=5000)
    parser.add_argument("--times", type=int, default=401)
    parser.add_argument("--saved", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sensitivity", action="store_true")
    parser.add_argument("--out", metavar="FILE.json")
    args = parser.parse_args(argv)
    walls: dict[str, list[float]] = {}
    with tempfile.TemporaryDirectory(prefix="lugre-trajectories-") as tmp:
        root = Path(tmp)
        paths = configs(root, args.members, args.times, args.saved, args.sensitivity)
        for round_ in range(args.repeats + 1):
            for name, path in paths.items():
                row = run(path, root / f"out-{name}")
                if round_:  # the first round compiles and exports each solve
                    walls.setdefault(name, []).append(row["wall_s"])
                print(json.dumps({"round": round_, "config": name, **row}), flush=True)
    medians = {name: statistics.median(w) for name, w in walls.items()}
    ratios = {name: medians[name] / medians["plain"] for name in medians}
    for name in medians:
        print(f"{name:>12}: {medians[name]:7.2f} s  ({ratios[name]:.3f}× plain)")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({
            "members": args.members, "times": args.times, "saved": args.saved,
            "sensitivity": args.sensitivity, "repeats": args.repeats, "walls_s": walls,
            "median_wall_s": medians, "ratio_to_plain": ratios,
            "cpu": cpu_model(), "cpus": os.cpu_count(),
            "load_average_end": os.getloadavg(),
        }, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
