"""The Python API's front door (`lugre_jax.run_sweep`, `design`, `close`): a second sweep
starts no process and gives the CLI's table; a config as a dict, with overrides; the
kept pool ends on `close()` and at exit, and is replaced where a worker died; a bad
config is refused with nothing written."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.api import inputs
from lugre_jax.bench.members import config_text
from lugre_jax.errors import InputError, UsageError
from lugre_jax.execution.processes import parent_pid
from lugre_jax.execution.progress import Progress
from lugre_jax.sweep import ConfigError, load_config

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="processes read from /proc")

# The benchmark's members (the main job's four ranges), on the default two workers.
CONFIG = config_text(24, execution={"workers": 2})
# What two runs of one config may differ in: when and how fast they ran, where they wrote,
# and which worker took which segment (the slots' lockstep follows from that).
RUN_DEPENDENT = {"started", "finished", "seconds", "wall_seconds", "solve_seconds",
                 "members_per_second", "segment_seconds_median", "worker_seconds", "executor",
                 "results", "lockstep", "slot_steps"}  # fmt: skip


def descendants(pid: int) -> set[int]:
    """Every live process below `pid` (its children, theirs, ...: the pool's zygote and the
    workers it forked), from /proc."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and parent_pid(int(entry.name)) == pid:
            found |= {int(entry.name)} | descendants(int(entry.name))
    return found


def wait_for(condition, timeout: float = 30.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.05)
    return condition()


@pytest.fixture(scope="module")
def config_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "sweep.toml"
    path.write_text(CONFIG)
    yield path
    lj.close()  # the pool this module kept: no worker outlives it


@pytest.fixture(scope="module")
def cli_table(config_path, tmp_path_factory):
    """The config swept by the CLI, whose pool is its own and ends with it."""
    before = descendants(os.getpid())
    out = tmp_path_factory.mktemp("cli") / "out"
    assert cli.main(["sweep", str(config_path), "--out", str(out), "--no-progress",
                     "--no-plots"]) == 0  # fmt: skip
    assert wait_for(lambda: descendants(os.getpid()) <= before)  # one shot: it closed its pool
    return lj.load(out), json.loads((out / "run.json").read_text())


def comparable(run: dict) -> str:
    """run.json's facts of the members, as JSON (NaN and lists compare as written)."""
    return json.dumps({k: v for k, v in run.items() if k not in RUN_DEPENDENT},
                      sort_keys=True, default=str)  # fmt: skip


def test_second_call_starts_no_process_and_both_equal_the_cli(config_path, cli_table, tmp_path):
    table, run = cli_table
    lj.close()
    before = descendants(os.getpid())
    first = lj.run_sweep(config_path, tmp_path / "first", progress=False)
    pool = descendants(os.getpid()) - before
    assert len(pool) == 3  # the zygote and its two workers
    second = lj.run_sweep(config_path, tmp_path / "second", progress=False)
    assert descendants(os.getpid()) - before == pool  # the same processes, no new one
    assert not first.run["executor"]["reused"] and second.run["executor"]["reused"]
    for result in (first, second):
        # Workers under the same environment as the CLI's solve the same members bit for
        # bit, whichever worker takes which segment.
        pd.testing.assert_frame_equal(result.table, table)
        assert comparable(result.run) == comparable(run)
        assert result.table.attrs["units"] == table.attrs["units"]
        on_disk = json.loads((result.out / "run.json").read_text())
        assert comparable(on_disk) == comparable(result.run)
    assert second.trajectories is None  # the config has no [output]
    assert not (second.out / "plots").exists()  # a notebook draws its own
    counts = ", ".join(f"{k}: {v}" for k, v in sorted(run["status_counts"].items()))
    assert f"24 members ({counts})" in repr(second) and str(second.out) in repr(second)


def test_dict_config_and_overrides_are_the_file_so_edited(config_path, tmp_path):
    """A dict of the config's tables with overrides, nested and dotted, sweeps what the
    file with those edits sweeps; another [base] is another solve, in the same workers."""
    raw = tomllib.loads(CONFIG)
    edited = tmp_path / "edited.toml"
    edited.write_text(config_text(12, execution={"workers": 2}) + "[base]\nFs = 200.0\n")
    reference = lj.run_sweep(edited, tmp_path / "file", progress=False)
    workers = descendants(os.getpid())
    nested = lj.run_sweep(raw, tmp_path / "nested", progress=False, sweep={"n": 12},
                          base={"Fs": 200.0})  # fmt: skip
    dotted = lj.run_sweep(raw, tmp_path / "dotted", progress=False,
                          **{"sweep.n": 12, "base.Fs": 200.0})  # fmt: skip
    assert descendants(os.getpid()) == workers
    for result in (nested, dotted):
        assert len(result.table) == 12 and result.run["config_path"] == "<dict>"
        pd.testing.assert_frame_equal(result.table, reference.table)
        assert result.run["config_sha256"] == reference.run["config_sha256"]
    assert raw == tomllib.loads(CONFIG)  # the caller's dict is left as it was
    # Fs moves the plateau: the override reached the solve (not only the record).
    plain = lj.run_sweep(config_path, tmp_path / "plain", progress=False, sweep={"n": 12})
    assert not np.allclose(plain.table["v_plateau"], reference.table["v_plateau"])
    np.testing.assert_array_equal(plain.table["m"], reference.table["m"])  # the same members


def test_trajectories_are_opened_on_access(config_path, tmp_path):
    sweep = lj.run_sweep(config_path, tmp_path / "saved", progress=False, sweep={"n": 8},
                         output={"times": {"start": 0.0, "stop": 1.5, "step": 0.05},
                                 "variables": ["v"], "trajectories": "all"})  # fmt: skip
    assert "trajectories" not in vars(sweep)  # nothing read until asked
    saved = sweep.trajectories
    assert list(saved["member"]) == list(range(8)) and saved.sizes["t"] == 31
    # At the end of the run (t1 = 1.5 s) a settled member moves at its plateau velocity.
    settled = sweep.table["settled"].to_numpy(bool)
    assert settled.any()
    np.testing.assert_allclose(saved["v"].isel(t=-1).values[settled],
                               sweep.table["v_plateau"].to_numpy()[settled], rtol=1e-3)  # fmt: skip
    assert "trajectories: saved, opened on access" in repr(sweep)


def test_a_loaded_config_runs_and_refuses_overrides(config_path, tmp_path):
    loaded = load_config(config_path, {"sweep.n": 6})
    assert len(lj.run_sweep(loaded, tmp_path / "loaded", progress=False).table) == 6
    with pytest.raises(InputError, match="need the config as a path or a dict"):
        lj.run_sweep(loaded, tmp_path / "refused", sweep={"n": 8})
    assert not (tmp_path / "refused").exists()


def test_a_dead_worker_pool_is_replaced_and_close_ends_it(config_path, cli_table, tmp_path):
    lj.close()
    before = descendants(os.getpid())
    first = lj.run_sweep(config_path, tmp_path / "warm", progress=False, sweep={"n": 8})
    pool = descendants(os.getpid()) - before
    (zygote,) = {pid for pid in pool if parent_pid(pid) == os.getpid()}
    victim = min(pool - {zygote})
    os.kill(victim, signal.SIGKILL)
    assert wait_for(lambda: parent_pid(victim) is None)  # dead between two sweeps
    again = lj.run_sweep(config_path, tmp_path / "again", progress=False)
    assert not again.run["executor"]["reused"] and again.run["executor"]["worker_deaths"] == 0
    assert len(descendants(os.getpid()) - before - pool) == 3  # a new pool, whole
    pd.testing.assert_frame_equal(again.table, cli_table[0])
    assert first.run["executor"]["kept"]
    lj.close()
    assert wait_for(lambda: descendants(os.getpid()) <= before)  # no child of it left
    lj.close()  # nothing left to close: a no-op


BAD = {
    "unknown key": ({"sweep": {"samples": 5}}, ConfigError, "<dict>: sweep.samples"),
    "not a dotted key": ({"n": 5}, ConfigError, "n: unknown key"),
    "non-physical member": ({"params": {"m": {"low": -10.0}}}, ConfigError,
                            "m must be positive"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
@pytest.mark.parametrize("out", ["given", "temporary"])
def test_a_bad_config_is_refused_with_nothing_written(config_path, tmp_path, monkeypatch,
                                                      case, out):  # fmt: skip
    overrides, error, expected = BAD[case]
    monkeypatch.setattr("tempfile.tempdir", str(tmp_path))  # where out=None would write
    raw = tomllib.loads(CONFIG)
    target = tmp_path / "out" if out == "given" else None
    with pytest.raises(error) as caught:
        lj.run_sweep(raw, target, progress=False, **overrides)
    assert isinstance(caught.value, UsageError) and expected in str(caught.value)
    assert len(str(caught.value).splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


def test_nested_overrides_are_dotted_keys():
    nested = {"sweep": {"n": 5}, "params": {"m": {"low": 1.0, "high": 2.0}}, "base.Fs": 2.0,
              "spec": {}}  # fmt: skip
    assert inputs.dotted(nested) == {"sweep.n": 5, "params.m.low": 1.0, "params.m.high": 2.0,
                                     "base.Fs": 2.0}  # fmt: skip


def test_config_of_another_type_is_refused():
    with pytest.raises(InputError, match="config must be a path, a dict"):
        lj.run_sweep(42)


def test_progress_is_tqdm_auto_in_a_notebook(monkeypatch):
    from tqdm import auto, std

    plain = Progress(5, 0, True)
    assert type(plain.bar) is std.tqdm
    plain.close()
    monkeypatch.setitem(sys.modules, "ipykernel", type(sys)("ipykernel"))
    notebook = Progress(5, 0, True)
    assert isinstance(notebook.bar, auto.tqdm)
    notebook.close()


def test_a_fresh_process_needs_no_setup_and_leaves_nothing(config_path, tmp_path):
    """Float64 without `runtime.configure()` and without JAX at import; at exit, the kept
    pool's workers and the temporary directory are gone."""
    script = textwrap.dedent(f"""
        import os, sys
        import lugre_jax as lj
        assert "jax" not in sys.modules
        sweep = lj.run_sweep({str(config_path)!r}, progress=False, sweep={{"n": 8}})
        import jax
        from tests.test_api import descendants
        print(jax.config.x64_enabled, sweep.temporary, sweep.out, len(sweep.table))
        print(*descendants(os.getpid()))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=600, cwd=Path(__file__).parents[1])  # fmt: skip
    assert done.returncode == 0, done.stderr
    facts, pool = done.stdout.splitlines()[:2]
    x64, temporary, out, rows = facts.split()
    assert (x64, temporary, rows) == ("True", "True", "8")
    assert not Path(out).exists()
    pool = [int(pid) for pid in pool.split()]
    assert len(pool) == 3 and wait_for(lambda: all(parent_pid(pid) is None for pid in pool))


def test_design_from_a_dict_with_overrides(tmp_path):
    raw = {"design": {"kind": "target", "adjust": "C", "target_v_plateau": 0.05,
                      "starts": 1},
           "bounds": {"C": {"low": 0.2e-6, "high": 0.6e-6}}, "simulation": {"t1": 1.0}}  # fmt: skip
    result = lj.design(raw, tmp_path / "out", design={"target_v_plateau": 0.061})
    assert result["status"] == "ok" and result["v_plateau"] == pytest.approx(0.061, rel=1e-5)
    exact = float(lj.steady_state(lj.Params(C=result["fitted"]["C"])).v)
    assert exact == pytest.approx(0.061, rel=1e-10)  # the exact steady state of the design
    assert result.result["config"]["design"]["target_v_plateau"] == 0.061
    assert result.result["overrides"] == {"design.target_v_plateau": 0.061}
    assert {p.name for p in result.files} >= {"design.json", "velocity.png"}
    assert result.result["config_path"] == "<dict>" and result.out == tmp_path / "out"
    assert raw["design"]["target_v_plateau"] == 0.05
    with pytest.raises(ConfigError, match="<dict>: design.kind"):
        lj.design({"design": {"kind": "optimize"}}, tmp_path / "bad")
    assert not (tmp_path / "bad").exists()
