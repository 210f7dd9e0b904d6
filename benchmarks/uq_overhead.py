"""What uncertain inputs cost a sweep: the distribution mapping and the summary, against
the whole sweep's wall time.

    .venv/bin/python -m benchmarks.uq_overhead [--members 5000] [--repeats 3]
        [--out results/bench/uq_overhead.json] [--quick]

Two configs of the same members count and the same four parameters, sensitivities of
v_plateau and v_peak to all four: `sweeps/tolerances.toml` (distributions, m and E
correlated, a spec on v_plateau) and the same parameters as boxes (the ranges of
`sweeps/four_params.toml`, no correlation, no spec). After one warm-up run of each (the
compile), whole `lugre-jax sweep` processes run in alternating turns (the box first, then
the tolerances) into fresh directories; per turn:

- the wall time of each process, from start to exit;
- run.json's `seconds.summary` (the summary, spec probabilities, importance and
  convergence, computed once the table is assembled);
- the mapping: the coordinator generates the members twice (its checks, then the queue);
  timed in this process, `sampling.blocks` of the tolerances config against the box's
  (the same Sobol points through uniform ranges), twice the difference.

Reported: medians over turns of the share (mapping + summary) / wall of the tolerances
sweep, and of the walls' ratio tolerances ÷ box.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from lugre_jax.bench.members import config_text
from lugre_jax.sweep.provenance import cpu_model

ROOT = Path(__file__).resolve().parents[1]
TOLERANCES = ROOT / "sweeps" / "tolerances.toml"


def _configs(directory: Path, members: int) -> dict[str, Path]:
    tolerances = TOLERANCES.read_text().replace("n = 4096", f"n = {members}")
    assert f"n = {members}" in tolerances
    paths = {"box": directory / "box.toml", "tolerances": directory / "tolerances.toml"}
    paths["box"].write_text(config_text(members, t1=2.0, sensitivity=True,
                                        metrics=("v_plateau", "v_peak")))
    paths["tolerances"].write_text(tolerances)
    return paths


def _sweep(config: Path, out: Path) -> tuple[float, dict]:
    lugre = Path(sys.executable).with_name("lugre-jax")
    started = time.perf_counter()
    subprocess.run([str(lugre), "sweep", str(config), "--out", str(out), "--no-progress"],
                   check=True, stdout=subprocess.DEVNULL)  # fmt: skip
    wall = time.perf_counter() - started
    return wall, json.loads((out / "run.json").read_text())


def _mapping_seconds(paths: dict[str, Path], repeats: int = 5) -> float:
    from lugre_jax.sweep import load_config, sampling

    def generate(path: Path) -> float:
        config = load_config(path)
        started = time.perf_counter()
        for _ in sampling.blocks(config):
            pass
        return time.perf_counter() - started

    generate(paths["tolerances"])  # imports (scipy.special) not counted twice
    extra = [generate(paths["tolerances"]) - generate(paths["box"]) for _ in range(repeats)]
    return 2 * max(0.0, statistics.median(extra))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--members", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--quick", action="store_true", help="500 members, 1 turn")
    args = parser.parse_args(argv)
    members, repeats = (500, 1) if args.quick else (args.members, args.repeats)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        paths = _configs(tmp, members)
        for name, path in paths.items():  # warm-up: compile, caches
            _sweep(path, tmp / f"warm-{name}")
        mapping = _mapping_seconds(paths)
        turns = []
        for turn in range(repeats):
            walls, runs = {}, {}
            for name in ("box", "tolerances"):
                walls[name], runs[name] = _sweep(paths[name], tmp / f"{name}-{turn}")
            summary = runs["tolerances"]["seconds"]["summary"]
            turns.append({"wall_box": walls["box"], "wall_tolerances": walls["tolerances"],
                          "summary_seconds": summary, "mapping_seconds": mapping,
                          "share": (mapping + summary) / walls["tolerances"],
                          "ratio": walls["tolerances"] / walls["box"]})  # fmt: skip
            print(f"turn {turn}: box {walls['box']:.2f} s, tolerances {walls['tolerances']:.2f} s"
                  f" (summary {summary:.3f} s, mapping {mapping:.3f} s): share "
                  f"{turns[-1]['share']:.1%}")  # fmt: skip
    result = {
        "members": members,
        "cpu": cpu_model(),
        "turns": turns,
        "median_share": statistics.median(t["share"] for t in turns),
        "median_ratio": statistics.median(t["ratio"] for t in turns),
        "config": tomllib.loads(TOLERANCES.read_text())["sweep"],
    }
    share, ratio = result["median_share"], result["median_ratio"]
    print(f"{members} members: mapping + summary = {share:.1%} of the sweep's wall (median of "
          f"{repeats}); tolerances ÷ box wall {ratio:.3f}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
