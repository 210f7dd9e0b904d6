"""Ctrl-C at random moments of each long command: is every interrupt clean?

    .venv/bin/python -m benchmarks.interrupts [--runs N] [--runs-study N] [--only NAME ...]
        [--at LO HI] [--seed S] [--out results/bench/interrupts.json]

Each run starts one `lugre-jax` command in a session of its own (as a terminal starts a
job), sends SIGINT to its process group at a moment drawn uniformly from `--at` (seeded:
`--seed`), and checks what a user would see:

- the exit code: 130, or 0 where the command finished first (within `LATE` of the
  signal: later, the interrupt was lost);
- stderr: only the "lugre-jax: interrupted..." line and progress-bar lines (no
  "Exception ignored", no traceback, no "KeyboardInterrupt", no resource_tracker
  warning, no message of a crashing runtime);
- no process of its session left once it has exited (after `GRACE` seconds);
- no file half-written in its output directory: each JSON, parquet, PNG, CSV and
  NetCDF file there reads back whole, and no temporary file is left.

The configs are the repository's, made small through a temporary copy (fewer members,
draws, warm-up), so a run is dominated by start-up and compiling, the moments most
likely to expose an interrupt that lands where the program cannot stop. `--runs-study`
runs (default 100) of the Bayes and robust studies, `--runs` (default 10) of every other
command. Writes `--out` and prints a summary; exit 1 if any run was not clean.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
GRACE = 3.0  # s: a child killed by its parent's death (PR_SET_PDEATHSIG) takes a moment
TIMEOUT = 120.0  # s after the interrupt: a run still going by then hangs
LATE = 1.0  # s: a run that exits 0 later than this after the interrupt did not stop
# Smaller copies of the repository's configs: (key, value) set in the copy.
SMALL = {
    "bayes": ("bayes_paper.toml", {"warmup": 40, "draws": 40}),
    "robust": ("robust_throttle.toml", {"members": 128, "validation_members": 256}),
    "calibrate": ("calibrate_paper.toml", {}),
    "target": ("design_target.toml", {"starts": 2}),
    "sweep": ("four_params.toml", {"n": 1024}),
}
STUDIES = ("bayes", "robust")
COMMANDS = ("bayes", "robust", "calibrate", "target", "sweep", "sweep-dask", "classic",
            "reproduce", "bench")  # fmt: skip
# A progress bar's lines (tqdm, on stderr); the one line of an interrupt.
ALLOWED = (re.compile(r"^lugre-jax: interrupted"), re.compile(r"\d+/\d+ \["),
           re.compile(r"compiling the solve|starting: workers"), re.compile(r"^\s*$"))  # fmt: skip


def small_config(name: str, where: Path) -> Path:
    """A copy of `name`'s config with the `SMALL` values set (each key's first line)."""
    source, values = SMALL[name]
    text = (ROOT / "sweeps" / source).read_text()
    for key, value in values.items():
        text, count = re.subn(rf"(?m)^{key}\s*=\s*\S+", f"{key} = {value}", text, count=1)
        if not count:  # not in the file: the first table holds it
            text = re.sub(r"(?m)^(\[(design|sweep)\]\n)", rf"\g<1>{key} = {value}\n", text,
                          count=1)  # fmt: skip
    path = where / source
    path.write_text(text)
    for csv in (ROOT / "sweeps").glob("*.csv"):  # a table a config names
        shutil.copy(csv, where / csv.name)
    return path


def command(name: str, configs: Path, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "lugre_jax.cli"]
    if name in ("bayes", "robust", "calibrate", "target"):
        return [*cli, "design", str(small_config(name, configs)), "--out", str(out)]
    if name in ("sweep", "sweep-dask"):
        dask = ["--scheduler", "local:2"] if name == "sweep-dask" else []
        return [*cli, "sweep", str(small_config("sweep", configs)), "--out", str(out), *dask]
    if name == "classic":
        return [*cli, "classic", "stick-slip", "--out", str(out)]
    if name == "reproduce":
        return [*cli, "reproduce", "--out", str(out)]
    return [*cli, "bench", "--quick", "--out", str(out)]


def session_processes(sid: int) -> list[str]:
    """The processes of session `sid` still alive (not zombies): "pid command" each."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            found.append(f"{entry.name} {cmdline[:120]}")
    return found


def unreadable(path: Path) -> str | None:
    """Why `path` does not read back whole (None: it does)."""
    try:
        if path.name.startswith(".") and ".tmp-" in path.name:
            return "a temporary file left"
        suffix = path.suffix
        if suffix == ".json":
            json.loads(path.read_text())
        elif suffix == ".parquet":
            import pyarrow.parquet as pq

            pq.read_table(path)
        elif suffix == ".png":
            data = path.read_bytes()
            if not (data.startswith(b"\x89PNG") and data.endswith(b"IEND\xaeB`\x82")):
                return "not a whole PNG"
        elif suffix == ".csv":
            import pandas as pd

            pd.read_csv(path)
        elif suffix == ".nc":
            import xarray as xr

            xr.open_dataset(path).close()
        elif suffix == ".md" and not path.read_text().strip():
            return "empty"
    except Exception as exc:  # noqa: BLE001 - that is the finding
        return f"{type(exc).__name__}: {exc}"[:200]
    return None


def _as_from_a_terminal() -> None:
    """SIGINT handled by default, as in a shell's foreground job (this process may
    have it ignored, and a child would inherit that)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def one_run(name: str, at: float, scratch: Path) -> dict:
    configs, out = scratch / "configs", scratch / "out"
    configs.mkdir()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with open(scratch / "stderr", "wb") as err, open(scratch / "stdout", "wb") as stdout:
        proc = subprocess.Popen(command(name, configs, out), cwd=ROOT, env=env,
                                stdout=stdout, stderr=err, start_new_session=True,
                                preexec_fn=_as_from_a_terminal)  # fmt: skip
        started = time.monotonic()
        try:
            code = proc.wait(timeout=at)
            sent = False
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGINT)
            sent = True
            try:
                code = proc.wait(timeout=TIMEOUT)
            except subprocess.TimeoutExpired:
                code = None
        ended = time.monotonic()
    deadline = time.monotonic() + GRACE
    while (left := session_processes(proc.pid)) and time.monotonic() < deadline:
        time.sleep(0.05)
    if left:  # clean up after the finding
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    stderr = (scratch / "stderr").read_text(errors="replace")
    lines = [line for chunk in stderr.splitlines() for line in chunk.split("\r")]
    extra = [line for line in lines if not any(p.search(line) for p in ALLOWED)]
    damaged = {}
    if out.exists():
        for path in sorted(out.rglob("*")):
            if path.is_file() and (why := unreadable(path)):
                damaged[str(path.relative_to(out))] = why
    problems = []
    if code not in ((130, 0) if sent else (0,)):
        problems.append(f"exit {code}")
    elif sent and code == 0 and ended - started > at + LATE:
        problems.append(f"went on {ended - started - at:.1f} s after the interrupt")
    if sent and code == 130 and not any(ALLOWED[0].search(line) for line in lines):
        problems.append("no 'interrupted' line")
    if extra:
        problems.append("stderr: " + " | ".join(extra[:6])[:600])
    if left:
        problems.append(f"{len(left)} processes left: " + "; ".join(left[:3]))
    if damaged:
        problems.append(f"half-written: {damaged}")
    return {"command": name, "at_s": round(at, 3), "interrupted": sent, "exit": code,
            "exit_s": round(ended - started, 2), "clean": not problems,
            "problems": problems}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=10, help="runs of each other command")
    parser.add_argument("--runs-study", type=int, default=100,
                        help="runs of the Bayes and the robust study")
    parser.add_argument("--only", nargs="+", choices=COMMANDS, help="only these commands")
    parser.add_argument("--at", nargs=2, type=float, default=(4.0, 12.0), metavar=("LO", "HI"),
                        help="the interrupt's moment, uniform in [LO, HI] s (default 4 12)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "results/bench/interrupts.json"))
    args = parser.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    names = args.only or COMMANDS
    # Interleaved, so that a change in the machine's load spreads over every command.
    counts = {n: args.runs_study if n in STUDIES else args.runs for n in names}
    plan = [n for i in range(max(counts.values())) for n in names if i < counts[n]]
    runs = []
    for name in plan:
        at = float(rng.uniform(*args.at))
        with tempfile.TemporaryDirectory(prefix="lugre-interrupt-") as scratch:
            run = one_run(name, at, Path(scratch))
        runs.append(run)
        mark = "ok" if run["clean"] else "NOT CLEAN: " + "; ".join(run["problems"])
        print(f"{name:<11} at {at:5.2f} s: exit {run['exit']} after {run['exit_s']:.1f} s "
              f"{mark}", flush=True)  # fmt: skip
    summary = {name: {"runs": sum(r["command"] == name for r in runs),
                      "clean": sum(r["clean"] for r in runs if r["command"] == name),
                      "finished_first": sum(not r["interrupted"] for r in runs
                                            if r["command"] == name)}
               for name in names}  # fmt: skip
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps({"seed": args.seed, "at_s": list(args.at),
                                          "summary": summary, "runs": runs}, indent=1) + "\n")
    for name, row in summary.items():
        print(f"{name:<11} {row['clean']}/{row['runs']} clean "
              f"({row['finished_first']} finished before the interrupt)")  # fmt: skip
    return 0 if all(r["clean"] for r in runs) else 1


if __name__ == "__main__":
    sys.exit(main())
