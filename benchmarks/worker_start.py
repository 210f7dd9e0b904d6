"""How long a sweep worker takes to be ready: a fresh process, from start to a loaded solve.

    .venv/bin/python -m benchmarks.worker_start [--repeats 5] [--out FILE.json] [--quick]

Each measurement is a fresh process started as `WorkerPool` starts one (its environment:
`runtime.worker_environment`) that imports JAX, then opens a `Session` on the sweep
defaults' spec (1,000 four-parameter members' `engine.session_spec`, unpickled as a worker
receives it), which loads the compiled slot loop. Timed: the interpreter to `import jax`
done, then the `Session`. Recorded: where the compiled loop came from (`compiled.origins`)
and whether equinox, diffrax or scipy were imported. Two ways of loading it, alternating:

- `executable`: a cache as a sweep leaves it (a fresh one, filled by a first process that
  traces and compiles), the compiled executable loaded;
- `export`: a copy of that cache without the executables: the jax.export is lowered and
  XLA's executable read from its persistent cache (what happens where the executable
  cannot be used, e.g. on another CPU).

Alone on an otherwise idle core, so this is a worker's own start; in a sweep two start at
once beside the coordinator on two cores. `--quick`: one round.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from lugre_jax.runtime import worker_environment

_CHILD = """
import time
start = time.perf_counter()
import jax
imported = time.perf_counter()
import json, pickle, sys
from lugre_jax import compiled
from lugre_jax.runtime import configure
from lugre_jax.execution.session import Session

configure()
with open(sys.argv[1], "rb") as f:
    spec = pickle.load(f)
Session(spec)
ready = time.perf_counter()
print(json.dumps({"import_jax_s": imported - start, "session_s": ready - imported,
                  "origins": sorted(set(compiled.origins.values())),
                  "imported": [m for m in ("equinox", "diffrax", "scipy") if m in sys.modules]}))
"""


def _child(spec_file: Path, cache: Path) -> dict:
    env = {**os.environ, **worker_environment(), "LUGRE_JAX_CACHE": str(cache)}
    out = subprocess.run([sys.executable, "-c", _CHILD, str(spec_file)], env=env,
                         capture_output=True, text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _drop_executables(cache: Path) -> None:
    for path in (cache / "exported").glob("*.xla"):
        path.unlink()


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--out", metavar="FILE.json")
    args = parser.parse_args(argv)
    repeats = 1 if args.quick else args.repeats
    from lugre_jax.bench.members import sweep_config
    from lugre_jax.sweep.engine import session_spec

    with tempfile.TemporaryDirectory(prefix="lugre-start-") as tmp:
        root = Path(tmp)
        spec_file = root / "spec.pickle"
        spec_file.write_bytes(pickle.dumps(session_spec(sweep_config(1000))))
        warm = root / "cache"  # a cache of its own: the first child traces and compiles
        _child(spec_file, warm)
        export = root / "export-cache"
        shutil.copytree(warm, export)
        for _ in range(2):  # XLA's cache then holds every copy: nothing more is saved
            _drop_executables(export)
            _child(spec_file, export)
        rounds = {"executable": [], "export": []}
        for _ in range(repeats):
            rounds["executable"].append(_child(spec_file, warm))
            _drop_executables(export)
            rounds["export"].append(_child(spec_file, export))
    summary = {}
    for name, runs in rounds.items():
        summary[name] = {
            "import_jax_s": statistics.median(r["import_jax_s"] for r in runs),
            "session_s": statistics.median(r["session_s"] for r in runs),
            "origins": sorted({o for r in runs for o in r["origins"]}),
            "imported": sorted({m for r in runs for m in r["imported"]}),
        }
        s = summary[name]
        print(f"{name:>10}: import jax {s['import_jax_s']:.2f} s, then the session "
              f"{s['session_s']:.2f} s (compiled loop from: {', '.join(s['origins'])}; "
              f"imported: {', '.join(s['imported']) or 'none of equinox, diffrax, scipy'})")
    if args.out:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"repeats": repeats, "summary": summary, "rounds": rounds,
                                   "load_average": os.getloadavg()}, indent=1) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
