"""Faults of the disk under a sweep: a write refused (a full disk, a file-size limit) and a
part damaged on disk (a crash of the machine, a user's edit). Nothing saved is lost, no
traceback, and `--resume` ends with every member exactly once, with an uninterrupted run's
values."""

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from test_sweep import NARROW, SMALL

from lugre_jax import cli

# test_sweep's 24 members through 8 slots in segments of 2: a part per call, several parts.
CONFIG = SMALL.replace("workers = 0", NARROW)


# Sets the limit, then becomes the command: the limit and SIGXFSZ ignored outlive exec. (A
# `preexec_fn` would run Python in a child forked from this process's JAX threads.)
_LIMITED = """
import os, resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
os.execv(sys.argv[2], sys.argv[2:])
"""


def _sweep(config: Path, out: Path, *extra: str, fsize: int | None = None):
    """`lugre-jax sweep` in a process of its own, each of its files limited to `fsize`
    bytes (RLIMIT_FSIZE, as a full disk would refuse a write: EFBIG, with SIGXFSZ ignored
    so that the write fails rather than the process). Its cache directory is the
    module's own, beside the config: a limited run that had to compile would leave XLA's
    entry cut short there (JAX writes it in place), not in the cache of every test."""
    command = [sys.executable, "-m", "lugre_jax.cli", "sweep", str(config), "--out", str(out),
               "--no-progress", *extra]  # fmt: skip
    if fsize is not None:
        command = [sys.executable, "-c", _LIMITED, str(fsize), *command]
    env = dict(os.environ, LUGRE_JAX_CACHE=str(config.parent / "cache"))
    return subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run (which also leaves the compiled solve in the module's cache,
    so that the limited runs below write nothing there)."""
    root = tmp_path_factory.mktemp("ref")
    config = root / "sweep.toml"
    config.write_text(CONFIG)
    done = _sweep(config, root / "out")
    assert done.returncode == 0, done.stderr
    return config, root / "out"


def _numeric(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=["status", "pass"]).astype(float)


def _assert_complete(out: Path, reference_out: Path) -> None:
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24))  # every member exactly once, in order
    expected = pd.read_parquet(reference_out / "results.parquet")
    np.testing.assert_allclose(_numeric(table), _numeric(expected), rtol=1e-13)


def _size(path: Path) -> int:
    return path.stat().st_size


@pytest.mark.parametrize("target", ["part", "table", "plots"])
def test_a_refused_write_stops_with_one_line_and_resume_completes(reference, tmp_path,
                                                                   target):  # fmt: skip
    config, ref = reference
    parts = sorted((ref / "parts").glob("*.parquet"))
    # A limit just below the first file of each kind that the sweep writes, above every
    # file it writes before it (parts, then the table, then the figure, then run.json).
    fsize = {"part": min(map(_size, parts)), "table": _size(ref / "results.parquet"),
             "plots": _size(ref / "plots" / "sweep.png")}[target] - 1  # fmt: skip
    before = {"part": [ref / "manifest.json"], "table": parts,
              "plots": [*parts, ref / "results.parquet"]}[target]  # fmt: skip
    assert max(map(_size, before)) <= fsize
    out = tmp_path / "out"
    failed = _sweep(config, out, fsize=fsize)
    assert failed.returncode == 1, failed.stderr
    lines = failed.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in failed.stderr, failed.stderr
    assert str(out) in lines[0] and "File too large" in lines[0] and "--resume" in lines[0]
    # What was written before stays readable; nothing half-written is left.
    saved = sorted((out / "parts").glob("*.parquet"))
    for path in saved:
        pq.read_table(path)
    assert not [p for p in (out / "parts").iterdir() if ".tmp-" in p.name]
    if target == "part":
        assert saved == [] and not (out / "results.parquet").exists()
    else:
        assert len(saved) == len(parts)
    assert not (out / "run.json").exists()
    resumed = _sweep(config, out, "--resume")  # the limit lifted
    assert resumed.returncode == 0, resumed.stderr
    _assert_complete(out, ref)
    assert (out / "run.json").exists() and (out / "plots" / "sweep.png").exists()


def _damage(path: Path, how: str) -> None:
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        path.write_text("member,v_plateau\n0,0.05\n")  # a user's CSV saved over it


def test_damaged_parts_are_solved_again_on_resume(reference, tmp_path):
    config, ref = reference
    out = tmp_path / "out"
    assert _sweep(config, out).returncode == 0
    parts = sorted((out / "parts").glob("main-*.parquet"))
    assert len(parts) >= 3
    lost = {p.name: set(pq.read_table(p, columns=["member"])["member"].to_pylist())
            for p in parts[:2]}  # fmt: skip
    _damage(parts[0], "truncated")
    _damage(parts[1], "not parquet")
    (out / "results.parquet").unlink()  # as if the machine crashed before the table
    (out / "run.json").unlink()
    resumed = _sweep(config, out, "--resume")
    assert resumed.returncode == 0, resumed.stderr
    warnings = [line for line in resumed.stderr.splitlines() if "lugre-jax: warning" in line]
    assert len(warnings) == 2 and "Traceback" not in resumed.stderr, resumed.stderr
    for part, line in zip(parts[:2], warnings, strict=True):
        assert str(part) in line and "solved again" in line
        assert (part.parent / (part.name + ".damaged")).exists()  # kept aside for a look
    _assert_complete(out, ref)
    # Those members were solved in this run, and only those.
    run = json.loads((out / "run.json").read_text())
    assert run["solved_this_run"] == sum(map(len, lost.values()))


@pytest.mark.parametrize("how", ["truncated", "not parquet"])
def test_report_names_a_damaged_table(reference, tmp_path, capsys, how):
    config, ref = reference
    out = tmp_path / "out"
    assert _sweep(config, out, "--no-plots").returncode == 0
    _damage(out / "results.parquet", how)
    assert cli.main(["report", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out / "results.parquet") in err[0] and "damaged" in err[0]
    assert not (out / "report").exists()
    # --resume assembles the table again from the parts, and the report is made.
    assert _sweep(config, out, "--resume", "--no-plots").returncode == 0
    _assert_complete(out, ref)
    assert cli.main(["report", str(out)]) == 0


def test_atomic_write_leaves_no_file_when_refused(tmp_path):
    """runtime.atomic_path: a write that fails leaves the old file (or none), no temporary."""
    code = (
        "import resource, signal, sys\n"
        "from pathlib import Path\n"
        "from lugre_jax.runtime import write_atomic\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (1000, 1000))\n"
        "path = Path(sys.argv[1])\n"
        "write_atomic(path, b'old')\n"
        "try:\n"
        "    write_atomic(path, b'x' * 5000)\n"
        "except OSError as exc:\n"
        "    print(exc.errno)\n"
    )
    path = tmp_path / "file"
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, check=True)  # fmt: skip
    assert done.stdout.strip() == str(errno.EFBIG)
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["file"]
