"""Two installs of lugre-jax on the same sweep, whole processes: is a change no slower?

    .venv/bin/python -m benchmarks.compare_installs OTHER/.venv/bin/lugre-jax
        [--members 5000] [--rounds 6] [--sensitivity] [--out FILE.json]

OTHER is another checkout with its own environment (e.g. `git worktree add /tmp/old
COMMIT && make -C /tmp/old setup`); the second install is this one's. Both run
`lugre-jax sweep CONFIG --out DIR --no-progress --replace` (plots on, the default pool) on
the same config of the four-parameter ranges, alternating, one warm-up round first (each
compiles and exports its solve once); medians of the wall times and of run.json's set-up
and solve seconds, and the ratio this ÷ other.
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

from lugre_jax.bench.members import write_config
from lugre_jax.sweep.provenance import cpu_model

THIS = str(Path(sys.executable).with_name("lugre-jax"))


def run(binary: str, config: Path, out: Path) -> dict:
    start = time.perf_counter()
    command = [binary, "sweep", str(config), "--out", str(out), "--no-progress", "--replace"]
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{binary}: {done.stderr}")
    seconds = json.loads((out / "run.json").read_text())["seconds"]
    return {"wall_s": wall, "setup_s": seconds["setup"], "solve_s": seconds["solve"]}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("other", help="the other install's lugre-jax executable")
    parser.add_argument("--members", type=int, default=5000)
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--sensitivity", action="store_true")
    parser.add_argument("--out", metavar="FILE.json")
    args = parser.parse_args(argv)
    installs = {"other": args.other, "this": THIS}
    rows: dict[str, list[dict]] = {name: [] for name in installs}
    with tempfile.TemporaryDirectory(prefix="lugre-installs-") as tmp:
        root = Path(tmp)
        config = write_config(root, args.members, sensitivity=args.sensitivity)
        for round_ in range(args.rounds + 1):
            for name, binary in installs.items():
                row = run(binary, config, root / f"out-{name}")
                if round_:  # the first round compiles and exports each solve
                    rows[name].append(row)
                print(json.dumps({"round": round_, "install": name, **row}), flush=True)
    medians = {name: {key: statistics.median(r[key] for r in rs) for key in rs[0]}
               for name, rs in rows.items()}  # fmt: skip
    ratio = medians["this"]["wall_s"] / medians["other"]["wall_s"]
    for name, m in medians.items():
        print(f"{name:>6}: wall {m['wall_s']:.2f} s, set-up {m['setup_s']:.2f} s, "
              f"solve {m['solve_s']:.2f} s")  # fmt: skip
    print(f"this ÷ other (wall): {ratio:.3f}")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({
            "other": args.other, "members": args.members, "sensitivity": args.sensitivity,
            "rounds": rows, "medians": medians, "ratio_this_to_other": ratio,
            "cpu": cpu_model(), "cpus": os.cpu_count(), "load_average_end": os.getloadavg(),
        }, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
