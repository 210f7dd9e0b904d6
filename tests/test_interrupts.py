"""Ctrl-C (SIGINT to the process group, as a terminal sends it) in every long command:
exit 130, one line on stderr and nothing else, nothing half-written, no process left;
and the mechanism of `lugre_jax.interrupts` on its own, in plain Python processes.

Each command runs in a session of its own through `cli.run` (the console script's
path), with SIGINT handled as from a terminal (a test process may ignore it, and a child
inherits that). The signal is sent once the command's work has started: the function
named is wrapped to print a line on stdout when it is called (and, for the Bayes study,
once its chains' processes exist).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STARTED = "work started"

# `cli.run` with `MODULE:FUNCTION` wrapped to say when it is called.
_CLI = f"""
import functools, importlib, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
from lugre_jax import cli, interrupts
interrupts.install()  # first, as `cli.run` does: before an import starts a thread
module, name = sys.argv[1].split(":")
*owner, name = [importlib.import_module(module), *name.split(".")]
owner = functools.reduce(getattr, owner)  # a module, or a class of it
original = getattr(owner, name)
@functools.wraps(original)
def said(*args, **kwargs):
    print({STARTED!r}, flush=True)
    return original(*args, **kwargs)
setattr(owner, name, said)
cli.run(sys.argv[2:])
"""


def _descendants(pid: int) -> set[int]:
    """The live processes below `pid` (Linux's /proc)."""
    parents = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(entry.name)] = int(fields[1])
    found, frontier = set(), {pid}
    while frontier:
        frontier = {child for child, parent in parents.items() if parent in frontier}
        found |= frontier
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def _interrupt(where: str, *args: str, children: int = 0, timeout: float = 240.0):
    """Run `lugre-jax ARGS`, SIGINT its group once `where` is called (and it has
    `children` processes below it); its exit code, stdout, stderr and the processes it
    had below it then."""
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-c", _CLI, where, *args], env=env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)  # fmt: skip
    line = proc.stdout.readline()  # the wrapped function was called
    assert line.strip() == STARTED, (line, proc.communicate())
    deadline = time.monotonic() + timeout
    while len(below := _descendants(proc.pid)) < children:
        assert time.monotonic() < deadline and proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=timeout)
    return proc.returncode, stdout, stderr, below | _descendants(proc.pid)


def _assert_clean(code, stderr, below, line=r"lugre-jax: interrupted"):
    """Exit 130, the one line, no process left (a child dies with its parent within
    moments: PR_SET_PDEATHSIG)."""
    assert code == 130, stderr
    assert re.fullmatch(line + r"[^\n]*\n", stderr), stderr
    deadline = time.monotonic() + 5.0
    while (left := [pid for pid in below if _alive(pid)]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not left, left


def _copy(source: str, tmp_path: Path, **values) -> Path:
    """A copy of `sweeps/SOURCE` with `[design]` or `[sweep]` keys set."""
    text = (ROOT / "sweeps" / source).read_text()
    for key, value in values.items():
        text, count = re.subn(rf"(?m)^{key}\s*=\s*\S+", f"{key} = {value}", text, count=1)
        if not count:
            text = re.sub(r"(?m)^(\[(design|sweep)\]\n)", rf"\g<1>{key} = {value}\n", text,
                          count=1)  # fmt: skip
    path = tmp_path / source
    path.write_text(text)
    return path


def test_sweep_interrupted_saves_its_parts(tmp_path):
    out = tmp_path / "out"
    config = _copy("four_params.toml", tmp_path, n=4096)  # 2 workers: the default
    code, _, stderr, below = _interrupt("lugre_jax.execution.executors:Recovery.returned",
                                        "sweep", str(config), "--out", str(out),
                                        "--no-progress", "--no-plots", children=3)  # fmt: skip
    _assert_clean(code, stderr, below, r"lugre-jax: interrupted: \d+ of 4096 members saved")
    assert not (out / "results.parquet").exists() and not (out / "run.json").exists()
    import pyarrow.parquet as pq

    for part in (out / "parts").glob("*.parquet"):  # each saved part reads back whole
        pq.read_table(part)


def test_bayes_interrupted_stops_its_chains(tmp_path):
    out = tmp_path / "out"
    config = _copy("bayes_paper.toml", tmp_path, workers=2)
    code, _, stderr, below = _interrupt("lugre_jax.studies.bayes.chains:sample_in_processes",
                                        "design", str(config), "--out", str(out),
                                        children=3)  # fmt: skip
    _assert_clean(code, stderr, below)
    assert not (out / "design.json").exists()


@pytest.mark.parametrize(("where", "source"), [
    ("lugre_jax.studies.robust.study:optimise", "robust_throttle.toml"),
    ("lugre_jax.studies.design:run_design", "calibrate_paper.toml"),
], ids=["robust", "calibrate"])  # fmt: skip
def test_design_interrupted_writes_nothing(tmp_path, where, source):
    out = tmp_path / "out"
    config = _copy(source, tmp_path)
    code, _, stderr, below = _interrupt(where, "design", str(config), "--out", str(out))
    _assert_clean(code, stderr, below)
    assert not (out / "design.json").exists()


@pytest.mark.parametrize(("where", "args"), [
    ("lugre_jax.experiments.reproduce:reproduce", ["reproduce"]),
    ("lugre_jax.experiments.classic:run", ["classic", "stick-slip"]),
], ids=["reproduce", "classic"])  # fmt: skip
def test_experiment_interrupted_leaves_whole_files(tmp_path, where, args):
    out = tmp_path / "out"
    code, _, stderr, below = _interrupt(where, *args, "--out", str(out))
    _assert_clean(code, stderr, below)
    for path in out.rglob("*") if out.exists() else ():
        if path.suffix == ".json":
            json.loads(path.read_text())
        elif path.suffix == ".png":
            assert path.read_bytes().endswith(b"IEND\xaeB`\x82"), path


# The mechanism alone, in a plain Python process: what it blocks, where it raises.
_PLAIN = """
import gc, signal, subprocess, sys, threading, time
signal.signal(signal.SIGINT, signal.default_int_handler)
from lugre_jax import interrupts
interrupts.install()
def mask():
    return signal.SIGINT in signal.pthread_sigmask(signal.SIG_BLOCK, ())
seen = {}
thread = threading.Thread(target=lambda: seen.update(thread=mask()))
thread.start(); thread.join()
with interrupts.children(tracker=True):
    child = subprocess.Popen(["sleep", "60"])
status = open(f"/proc/{child.pid}/status").read()
blocked = int(status.split("SigBlk:")[1].split()[0], 16)
seen["child"] = bool(blocked & (1 << (signal.SIGINT - 1)))
def busy(phase, info):  # a garbage-collector callback that takes a while
    if phase == "start":
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            pass
        seen["callback"] = "done"
interrupts.before_exec()  # as `lugre-jax worker` before it becomes `dask worker`
seen["exec"] = not mask()
signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
gc.callbacks.append(busy)
print(seen["thread"], seen["child"], seen["exec"], flush=True)
try:
    gc.collect()
    seen["after"] = "collected"
    threading.Event().wait()  # a wait with no timeout: Ctrl-C ends it
except KeyboardInterrupt:
    child.kill()
    print(seen.get("callback"), seen.get("after"), flush=True)
    sys.exit(130)
"""


def test_interrupt_lands_where_python_can_unwind():
    proc = subprocess.Popen([sys.executable, "-c", _PLAIN], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            start_new_session=True)  # fmt: skip
    # SIGINT blocked in a thread started after `install` and in a child started inside
    # `children()` (its /proc status), so only the main thread ever takes a Ctrl-C; and
    # unblocked again for a program this process becomes.
    assert proc.stdout.readline().split() == ["True", "True", "True"]
    os.killpg(proc.pid, signal.SIGINT)  # during the collector's callback
    stdout, stderr = proc.communicate(timeout=30)
    # Raised once the callback had returned, not inside it ("Exception ignored"), and
    # at the latest in the wait that followed, which it ended.
    assert proc.returncode == 130 and stderr == "", stderr
    assert stdout.split()[0] == "done"
