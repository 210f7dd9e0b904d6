"""The sweep engine: the same values however members are batched, nothing lost, bad input
refused."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.execution.executors import InProcess
from lugre_jax.execution.workers import READY_WAIT
from lugre_jax.studies.sweep_outputs import run_sweep
from lugre_jax.sweep import ConfigError, load_config, members
from lugre_jax.sweep.store import StoreError

SMALL = """
[sweep]
method = "sobol"
n = 24
seed = 3
[params.m]
low = 50.0
high = 110.0
[params.C]
low = 0.28e-6
high = 0.42e-6
[params.E]
low = 5e7
high = 5e8
scale = "log"
[simulation]
t1 = 1.0
[execution]
workers = 0
"""


# 8 slots: the 24 members come and go through the slots, a few per call.
NARROW = "workers = 0\nwidth = 8\nsegment = 2"


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def small_config(tmp_path_factory):
    return load_config(write(tmp_path_factory.mktemp("cfg"), SMALL))


@pytest.fixture(scope="module")
def reference_sweep(small_config, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "out"
    return run_sweep(small_config, out, executor=InProcess(), progress=False)


def _numeric(table: pd.DataFrame) -> pd.DataFrame:
    return table.drop(columns=["status", "pass"]).astype(float)


def test_sweep_writes_table_run_and_plots(reference_sweep, small_config):
    table, store = reference_sweep.table, reference_sweep.store
    assert len(table) == 24 and list(table["member"]) == list(range(24))
    for column in ["m", "C", "E", "v_plateau", "v_peak", "t_peak", "p2_peak", "settled",
                   "status", "num_steps", "t_settle", "F_plateau", "x_end"]:  # fmt: skip
        assert column in table.columns
    assert set(table["status"]) == {"ok"}
    on_disk = pd.read_parquet(store.results_path)
    pd.testing.assert_frame_equal(on_disk, table)
    saved = json.loads(store.run_path.read_text())
    assert saved["config_sha256"] == small_config.sha256()
    assert saved["status_counts"] == {"ok": 24}
    assert saved["versions"]["jax"] == jax.__version__
    assert saved["members_per_second"] > 0
    # Slot-steps ÷ the members' own steps: at least 1, and what the rows add up to.
    assert saved["lockstep"] >= 1.0 and saved["member_steps"] == int(table["num_steps"].sum())
    assert set(saved["seconds"]) == {"setup", "solve", "assemble", "plots", "summary", "total"}
    assert [p.name for p in store.plots_dir.glob("*.png")] == ["sweep.png"]
    assert not store.lock_path.exists() or store.lock_path.read_text()  # released


def test_sweep_plateau_matches_steady_state(reference_sweep, small_config):
    table = reference_sweep.table
    base = small_config.base_params()
    for row in table.head(6).itertuples():
        exact = float(lj.steady_state(base.replace(m=row.m, C=row.C, E=row.E)).v)
        # t1 = 1 s: the slowest (low-E) members are settled to ~1e-5 only.
        assert row.v_plateau == pytest.approx(exact, rel=5e-5)


def test_batched_equals_looped(reference_sweep, small_config):
    table = reference_sweep.table.head(5)
    settings = small_config.simulation
    for row in table.itertuples():
        looped = lj.simulate(lj.Params(m=row.m, C=row.C, E=row.E), t1=settings.t1,
                             solver=settings.solver, n_save=settings.n_save).metrics  # fmt: skip
        for key in ["v_plateau", "v_peak", "t_peak", "p2_peak", "x_end"]:
            # Unbatched code compiles to other kernels (other rounding), which can tip a
            # borderline step acceptance: values agree to the tolerance's order.
            assert getattr(row, key) == pytest.approx(looped[key], rel=1e-6, abs=0), key


def test_values_do_not_depend_on_order_or_segments(reference_sweep, small_config, tmp_path):
    """A member's arithmetic is its own slot's: neither its neighbours nor the segments it
    arrived in change its values (bit for bit where the slots vectorize alike)."""
    runs = []
    for order, segment in (("cost", 2), ("none", 5)):
        config = load_config(small_config.path, {"execution.order": order,
                                                 "execution.segment": segment,
                                                 "execution.width": 8})  # fmt: skip
        runs.append(run_sweep(config, tmp_path / order, executor=InProcess(), progress=False,
                              plots=False).table)  # fmt: skip
    np.testing.assert_array_equal(_numeric(runs[0]), _numeric(runs[1]))
    assert list(runs[0]["status"]) == list(runs[1]["status"])
    # 8 slots or 256: other vector code (XLA vectorizes by 8 lanes), the same values up to
    # rounding, which can tip a step's acceptance: agreement to the solver tolerance.
    np.testing.assert_allclose(runs[0]["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=2e-6)  # fmt: skip


@pytest.mark.parametrize("total,parts,size", [(5000, 2, 2048), (300, 2, 2048),
                                               (9000, 3, 1000), (7, 2, 2048)])  # fmt: skip
def test_segments_in_rounds_of_parts(total, parts, size):
    """Dask's cut (`parts`): every member once, in equal segments of at most `size`, as
    many as a multiple of `parts` (so the last round keeps every thread busy), each in cost
    order and of equal predicted cost (dealt in turn: the sums differ by at most the spread
    of one member's cost)."""
    from lugre_jax.model.names import DEFAULTS
    from lugre_jax.sweep.queue import predicted_cost, segments

    rng = np.random.default_rng(0)
    block = {"member": np.arange(total), "m": rng.uniform(40, 120, total)}
    cut = list(segments([block], DEFAULTS, size, total=total, parts=parts))
    sizes = [len(s.member) for s in cut]
    assert len(cut) % parts == 0 or total < parts
    assert max(sizes) <= size and max(sizes) - min(sizes) <= 1
    assert sorted(np.concatenate([s.member for s in cut])) == list(range(total))
    costs = [predicted_cost({"m": block["m"][s.member]}, DEFAULTS, len(s)) for s in cut]
    assert all(np.all(np.diff(c) <= 0) for c in costs)
    spread = np.ptp(np.concatenate(costs))
    sums = [c.sum() for c in costs if len(c) == max(sizes)]
    assert max(sums) - min(sums) <= spread


def test_slots_agree_with_chunks(reference_sweep, small_config):
    """The continuous loop and the chunked `diffeqsolve` path (the engine of sweeps before
    the slot loop, now the bench's peer `Chunks`; 8 members a chunk): the same method, so
    the same values to within the solver's tolerance (rtol 1e-6), not necessarily the same
    steps (XLA vectorizes the two differently, which can tip a step's acceptance)."""
    from lugre_jax.bench.solvers import Chunks
    from lugre_jax.solver.status import labels
    from lugre_jax.sweep.engine import session_spec

    varied = members(small_config)
    spec = dataclasses.replace(session_spec(small_config), width=8)
    rows = Chunks(spec).solve(varied["member"].to_numpy(),
                              {k: varied[k].to_numpy() for k in varied if k != "member"})
    chunks = pd.DataFrame(rows.columns).sort_values("member", ignore_index=True)
    chunks["status"] = labels(chunks["status"].to_numpy())
    slots = reference_sweep.table
    assert list(chunks["status"]) == list(slots["status"])
    for key in ("v_plateau", "v_peak", "p2_peak", "p2_plateau", "x_end"):
        np.testing.assert_allclose(chunks[key], slots[key], rtol=2e-6, err_msg=key)
    np.testing.assert_allclose(chunks["t_peak"], slots["t_peak"], rtol=1e-3)


def test_failed_members_get_status_and_nan(small_config, tmp_path):
    # A first-pass budget too small for most members, and no retry: statuses, not crashes.
    config = load_config(small_config.path, {"simulation.max_steps": 500,
                                             "execution.retry_max_steps": 0})  # fmt: skip
    result = run_sweep(config, tmp_path / "a", executor=InProcess(), progress=False, plots=False)
    failed = result.table[result.table["status"] == "max_steps"]
    assert 0 < len(failed) < len(result.table)
    assert failed["v_plateau"].isna().all() and failed["v_peak"].isna().all()
    ok = result.table[result.table["status"] == "ok"]
    assert ok["v_plateau"].notna().all()
    assert result.run["status_counts"]["max_steps"] == len(failed)


def test_retry_pass_rescues_stuck_members(reference_sweep, small_config, tmp_path):
    config = load_config(small_config.path, {"simulation.max_steps": 500,
                                             "execution.retry_max_steps": 20000})  # fmt: skip
    result = run_sweep(config, tmp_path / "b", executor=InProcess(), progress=False, plots=False)
    assert set(result.table["status"]) == {"ok"}
    retried = result.table["pass"] == "retry"
    assert retried.any() and result.run["retried_members"] == int(retried.sum())
    np.testing.assert_allclose(result.table["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=1e-6)  # fmt: skip


def test_existing_dir_refused_without_resume(reference_sweep, small_config):
    with pytest.raises(StoreError, match="resume=True"):
        run_sweep(small_config, reference_sweep.store.root, executor=InProcess(), progress=False)


def test_a_directory_of_figures_only_takes_a_sweep(small_config, tmp_path):
    """The main job's directory as a fresh clone has it (its figure and report, no table;
    the lock file of an ended sweep too) takes the sweep; anything else in it is refused,
    and nothing is written."""
    out = tmp_path / "out"
    (out / "plots").mkdir(parents=True)
    (out / "report").mkdir()
    (out / ".lock").write_text("1")
    (out / "plots" / "sweep.png").write_bytes(b"an old figure")
    run_sweep(small_config, out, executor=InProcess(), progress=False)
    assert (out / "results.parquet").exists() and (out / "plots" / "sweep.png").stat().st_size > 100
    other = tmp_path / "other"
    (other / "plots").mkdir(parents=True)
    (other / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not empty"):
        run_sweep(small_config, other, executor=InProcess(), progress=False)
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt", "plots"]


def test_resume_refuses_other_config(reference_sweep, small_config):
    other = load_config(small_config.path, {"sweep.seed": 4})
    with pytest.raises(StoreError, match="different config"):
        run_sweep(other, reference_sweep.store.root, resume=True, executor=InProcess())


def test_replace_starts_over_only_where_asked(reference_sweep, small_config, tmp_path):
    """`--replace` (`make run` passes it with `--resume`): a sweep of the same config is
    resumed, one of another config removed and run anew; nothing but a sweep's own files
    is ever removed."""
    import shutil

    out = tmp_path / "out"
    shutil.copytree(reference_sweep.store.root, out)
    (out / "plots").mkdir(exist_ok=True)
    same = run_sweep(small_config, out, resume=True, replace=True, executor=InProcess(),
                     progress=False, plots=False)  # fmt: skip
    assert same.run["resumed"] and same.run["solved_this_run"] == 0
    other = load_config(small_config.path, {"sweep.seed": 4})
    fresh = run_sweep(other, out, resume=True, replace=True, executor=InProcess(),
                      progress=False, plots=False)  # fmt: skip
    assert not fresh.run["resumed"] and fresh.run["solved_this_run"] == len(fresh.table)
    assert json.loads((out / "manifest.json").read_text())["config_sha256"] == other.sha256()
    assert not np.allclose(fresh.table["m"], reference_sweep.table["m"])  # the new members
    assert (out / "plots").is_dir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not empty"):
        run_sweep(small_config, out, replace=True, executor=InProcess(), progress=False)
    assert (out / "notes.txt").exists() and (out / "manifest.json").exists()


def test_replace_removes_the_report_of_the_sweep_it_replaces(reference_sweep, small_config,
                                                             tmp_path):
    import shutil

    out = tmp_path / "out"
    shutil.copytree(reference_sweep.store.root, out)
    (out / "report").mkdir()
    (out / "report" / "report.md").write_text("the old sweep's report")
    other = load_config(small_config.path, {"sweep.seed": 4})
    run_sweep(other, out, replace=True, executor=InProcess(), progress=False, plots=False)
    assert not (out / "report").exists() and (out / "results.parquet").exists()


def test_a_directory_holds_one_running_sweep(reference_sweep, small_config, tmp_path):
    from lugre_jax.sweep.store import SweepStore

    holder = SweepStore(tmp_path / "busy")
    holder.lock()
    try:
        with pytest.raises(StoreError, match=f"in use by process {os.getpid()}"):
            SweepStore(tmp_path / "busy").lock()
    finally:
        holder.release()
    SweepStore(tmp_path / "busy").lock()  # free again
    # A lock left by a dead process does not block: the OS releases it with the process.
    code = (f"from lugre_jax.sweep.store import SweepStore; SweepStore({str(tmp_path / 'd')!r})"
            ".lock(); import os; os.kill(os.getpid(), 9)")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=False)
    assert (tmp_path / "d" / ".lock").exists()
    SweepStore(tmp_path / "d").lock()


# The CLI as from an interactive terminal, with a pause after each part is saved:
# - Ctrl-C raises KeyboardInterrupt. A child inherits an *ignored* SIGINT from its parent,
#   and the test process may have one;
# - the signal lands while work remains, however fast the machine solves the members.
_SLOW_CLI = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
from lugre_jax.sweep import store
write = store.SweepStore.write_part
def slow(self, *args, **kwargs):
    out = write(self, *args, **kwargs)
    time.sleep(0.25)
    return out
store.SweepStore.write_part = slow
from lugre_jax import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def _cli(*args, slow: bool = False, env=None):
    command = [sys.executable, *(("-c", _SLOW_CLI) if slow else ("-m", "lugre_jax.cli")), *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip


def _wait_for_parts(out: Path, count: int, proc, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if len(list((out / "parts").glob("main-*.parquet"))) >= count:
            return
        if proc.poll() is not None:
            raise AssertionError(f"sweep ended early: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError("no part written in time")


def _saved_members(out: Path) -> list[int]:
    return sorted(m for f in (out / "parts").glob("main-*.parquet")
                  for m in pd.read_parquet(f, columns=["member"])["member"])  # fmt: skip


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGINT], ids=["kill", "ctrl-c"])
def test_resume_after_interruption(reference_sweep, small_config, tmp_path, how):
    out = tmp_path / "out"
    # Few slots and small segments: members finish (and are saved, a part per call) all
    # along the sweep, so the signal lands while work remains.
    config = write(tmp_path, SMALL.replace("workers = 0", NARROW))
    args = ["sweep", str(config), "--out", str(out), "--no-progress", "--no-plots"]
    proc = _cli(*args, slow=True)
    _wait_for_parts(out, 1, proc)
    proc.send_signal(how)
    _, stderr = proc.communicate(timeout=60)
    if how == signal.SIGINT:
        assert proc.returncode == 130 and "--resume" in stderr, stderr
    assert not (out / "results.parquet").exists()
    saved = _saved_members(out)
    assert 1 <= len(saved) < 24 and len(set(saved)) == len(saved)
    assert cli.main([*args, "--resume"]) == 0
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24))
    np.testing.assert_allclose(_numeric(table), _numeric(reference_sweep.table), rtol=1e-13)


def test_cli_sweep_on_workers_matches_in_process(reference_sweep, small_config, tmp_path):
    # The default executor, as a user gets it: worker processes that load (or compile and
    # export, then load) the solve while this process only coordinates.
    out = tmp_path / "out"
    proc = _cli("sweep", small_config.path, "--out", str(out), "--no-progress", "--no-plots",
                "--workers", "2")  # fmt: skip
    stdout, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    assert "plots" not in stdout  # says only what was done
    run = json.loads((out / "run.json").read_text())
    described = run["executor"]
    assert described["kind"] == "process-pool" and described["workers"] == 2
    # Waiting for the workers to start is start-up, not solve: the first segments wait for
    # every worker (unless one is READY_WAIT later than the first).
    ready = described["seconds_to_ready"]
    waited = max(ready) if max(ready) - min(ready) < READY_WAIT else min(ready)
    assert run["seconds"]["setup"] >= waited
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["status"]) == list(reference_sweep.table["status"])
    # The workers compile under the same XLA flags and equinox settings as each other, not
    # as this test process (other kernels): values agree to within the solver tolerance.
    np.testing.assert_allclose(table["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=1e-7)  # fmt: skip


def test_killed_worker_loses_nothing(reference_sweep, small_config, tmp_path):
    """A worker SIGKILLed mid-sweep (as the OOM killer would): its members are solved
    again by its replacement, every member exactly once, the same values."""
    out = tmp_path / "out"
    config = write(tmp_path, SMALL.replace("workers = 0", "workers = 2\nsegment = 3\nwidth = 8"))
    # The first worker given member 0 dies (SIGKILL) when it gets it; its replacement lives.
    marker = tmp_path / "killed"
    proc = _cli("sweep", str(config), "--out", str(out), "--no-progress", "--no-plots",
                env={"LUGRE_JAX_TEST_KILL_ON_MEMBER": f"0:{marker}"})  # fmt: skip
    _, stderr = proc.communicate(timeout=600)
    proc.stderr = stderr
    assert proc.returncode == 0, proc.stderr
    assert marker.exists(), "no worker was killed: nothing was tested"
    run = json.loads((out / "run.json").read_text())
    assert run["executor"]["worker_deaths"] == 1
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24)) and set(table["status"]) == {"ok"}
    np.testing.assert_allclose(table["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=1e-7)  # fmt: skip


def test_failed_solve_on_a_worker_loses_nothing(reference_sweep, small_config, tmp_path):
    """A solve that raises on a worker with more segments in flight: the worker starts its
    slots afresh, what it answers to the earlier requests is dropped, and every member is
    solved again elsewhere, exactly once, with the same values."""
    out = tmp_path / "out"
    config = write(tmp_path, SMALL.replace("workers = 0", "workers = 2\nsegment = 3\nwidth = 8"))
    marker = tmp_path / "failed"
    proc = _cli("sweep", str(config), "--out", str(out), "--no-progress", "--no-plots",
                env={"LUGRE_JAX_TEST_RAISE_ON_MEMBER": f"0:{marker}"})  # fmt: skip
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    assert marker.exists(), "no solve failed: nothing was tested"
    run = json.loads((out / "run.json").read_text())
    assert run["executor"]["worker_deaths"] == 0
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24)) and set(table["status"]) == {"ok"}
    np.testing.assert_allclose(table["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=1e-7)  # fmt: skip


def test_member_that_kills_every_worker_is_isolated(reference_sweep, small_config, tmp_path):
    """A member whose solve kills its worker each time: solved alone after two deaths, it
    gets status solver_failed; every other member is solved as usual."""
    out = tmp_path / "out"
    config = write(tmp_path, SMALL.replace("workers = 0", "workers = 2\nsegment = 3\nwidth = 8"))
    proc = _cli("sweep", str(config), "--out", str(out), "--no-progress", "--no-plots",
                env={"LUGRE_JAX_TEST_KILL_ON_MEMBER": "5"})  # fmt: skip
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24))
    assert table.loc[5, "status"] == "solver_failed" and np.isnan(table.loc[5, "v_plateau"])
    others = table.drop(index=5)
    assert set(others["status"]) == {"ok"}
    np.testing.assert_allclose(others["v_plateau"],
                               reference_sweep.table["v_plateau"].drop(index=5), rtol=1e-7)
    assert json.loads((out / "run.json").read_text())["executor"]["worker_deaths"] >= 3


BAD_CONFIGS = {
    "toml syntax": ("[sweep\nmethod = 'sobol'", "TOML syntax error"),
    "unknown parameter": (
        SMALL.replace("[params.E]", "[params.EE]"),
        "params.EE: unknown parameter",
    ),
    "low >= high": (SMALL.replace("high = 110.0", "high = 40.0"), "params.m: low must be below"),
    "log low <= 0": (SMALL.replace("low = 5e7", "low = 0.0"), "params.E.low: log scale"),
    "unknown method": (SMALL.replace('method = "sobol"', 'method = "sobel"'), "sweep.method"),
    "unknown key": (SMALL.replace("seed = 3", "seed = 3\nsamples = 5"), "sweep.samples"),
    "unknown table": (SMALL + "\n[solver]\nx = 1\n", "solver: unknown key"),
    "non-physical member": (SMALL.replace("low = 50.0", "low = -10.0"), "m must be positive"),
    "non-physical base": (SMALL + "\n[base]\nFc = 500.0\n", "Fc must not exceed Fs"),
    "bad solver": (SMALL.replace("t1 = 1.0", 't1 = 1.0\nsolver = "Euler"'), "simulation.solver"),
    "bad batching": (SMALL.replace("workers = 0", 'batching = "lanes"'), "execution.batching"),
    "missing n": (SMALL.replace("n = 24\n", ""), "sweep.n"),
    "missing table file": ('[sweep]\nmethod = "table"\nfile = "nope.csv"\n', "sweep.file"),
    "gate beyond the stroke": (SMALL.replace("t1 = 1.0", "t1 = 1.0\ngates = [[0.05, 0.5]]"),
                               "simulation.gates: a gate at 0.5 m lies beyond the available "
                               "stroke of member 0"),
    "too many members": (SMALL.replace("n = 24", "n = 1000000000000"), "1,000,000,000,000 "
                         "members: keeping track of them takes"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD_CONFIGS))
def test_bad_config_exits_2_and_writes_nothing(tmp_path, capsys, case):
    text, expected = BAD_CONFIGS[case]
    path = write(tmp_path, text)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err
    assert not out.exists()


def test_out_naming_a_file_exits_2(tmp_path, capsys):
    path = write(tmp_path, SMALL)
    target = tmp_path / "a-file"
    target.write_text("keep me")
    assert cli.main(["sweep", str(path), "--out", str(target), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "is not a directory" in err
    assert target.read_text() == "keep me"


def test_partitioned_results_read_as_one_table(reference_sweep, small_config, tmp_path,
                                               monkeypatch):  # fmt: skip
    """A table too large for memory is written as a parquet dataset that pandas (and
    pyarrow, Dask) read as one table: the same rows as the single file."""
    from lugre_jax.sweep import size

    monkeypatch.setattr(size, "SINGLE_FILE_SHARE", 0.0)
    result = run_sweep(small_config, tmp_path / "out", executor=InProcess(), progress=False,
                       plots=False)  # fmt: skip
    assert result.table is None and not result.store.results_path.exists()
    table = pd.read_parquet(result.store.dataset_dir).sort_values("member")
    pd.testing.assert_frame_equal(table.reset_index(drop=True), reference_sweep.table,
                                  check_dtype=False)  # fmt: skip


def test_table_config_column_checks(tmp_path):
    (tmp_path / "points.csv").write_text("m,sigma_0\n80,1e6\n")
    path = write(tmp_path, '[sweep]\nmethod = "table"\nfile = "points.csv"\n')
    with pytest.raises(ConfigError, match="did you mean 'sigma0'"):
        members(load_config(path))


def test_grid_members_are_the_product(tmp_path):
    text = "[sweep]\nmethod='grid'\n[params.m]\nvalues=[60.0, 80.0]\n[params.C]\n" \
           "low=0.3e-6\nhigh=0.4e-6\ncount=3\n"  # fmt: skip
    table = members(load_config(write(tmp_path, text)))
    assert len(table) == 6
    assert sorted(set(table["m"])) == [60.0, 80.0]
    np.testing.assert_allclose(sorted(set(table["C"])), [0.3e-6, 0.35e-6, 0.4e-6])


def test_members_are_generated_block_by_block_as_at_once(small_config):
    """Bounded memory: the Sobol and random sequences continue from block to block, so a
    block-wise sweep has the same members as one generated at once."""
    from lugre_jax.sweep import sampling

    for method in ("sobol", "random"):
        config = load_config(small_config.path, {"sweep.method": method, "sweep.n": 1000})
        whole = sampling.unit_samples(method, 1000, 3, config.seed)
        parts = np.concatenate(list(sampling.unit_blocks(method, 1000, 3, config.seed, 77)))
        np.testing.assert_array_equal(parts, whole)
        blocks = pd.concat([pd.DataFrame(b) for b in sampling.blocks(config, block=100)])
        assert list(blocks["member"]) == list(range(1000))


def _children(pid: int) -> list[int]:
    """The live child processes of `pid` (from /proc)."""
    from lugre_jax.execution.processes import parent_pid

    return [int(e.name) for e in Path("/proc").iterdir()
            if e.name.isdigit() and parent_pid(int(e.name)) == pid]  # fmt: skip


@pytest.mark.skipif(sys.platform != "linux", reason="workers are forked on Linux")
def test_pool_workers_are_forked_and_all_end():
    """The pool's workers are forked from one process that imported JAX (once), and none
    of the three outlives `close`; a killed worker's replacement is a process of its own."""
    from lugre_jax.execution.workers import WorkerPool

    before = set(_children(os.getpid()))
    pool = WorkerPool(2)
    try:
        (zygote,) = set(_children(os.getpid())) - before
        deadline = time.monotonic() + 60
        while len(_children(zygote)) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        forked = _children(zygote)
        assert len(forked) == 2
        os.kill(forked[0], signal.SIGKILL)
        replacement = pool._spawn()  # as the pool does once it sees the death
        assert set(_children(os.getpid())) - before == {zygote, replacement.process.pid}
    finally:
        pool.close()
    assert set(_children(os.getpid())) == before and not _children(zygote)


def test_sobol_points_are_scipys_and_kept(tmp_path, monkeypatch):
    """Scrambled Sobol points come from scipy.stats.qmc, and are read back from the cache
    directory the next time (scipy.stats not needed); a damaged file is replaced; no cache,
    no file; designs longer than the cache keeps stream from scipy block by block."""
    import warnings

    from scipy.stats import qmc

    from lugre_jax.sweep import sampling

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        expected = qmc.Sobol(d=3, scramble=True, seed=5).random(3000)
    monkeypatch.setenv("LUGRE_JAX_CACHE", str(tmp_path))
    np.testing.assert_array_equal(sampling.unit_samples("sobol", 3000, 3, 5), expected)
    (kept,) = (tmp_path / "samples").iterdir()
    generate = sampling._sobol

    def refuse(d, seed):
        raise AssertionError("generated, not read back")

    monkeypatch.setattr(sampling, "_sobol", refuse)
    np.testing.assert_array_equal(sampling.unit_samples("sobol", 1000, 3, 5), expected[:1000])
    monkeypatch.setattr(sampling, "_sobol", generate)
    kept.write_bytes(b"not an array")
    np.testing.assert_array_equal(sampling.unit_samples("sobol", 3000, 3, 5), expected)
    assert np.load(kept).shape == (4096, 3)
    monkeypatch.setenv("LUGRE_JAX_CACHE", "off")
    kept.unlink()
    np.testing.assert_array_equal(sampling.unit_samples("sobol", 3000, 3, 5), expected)
    assert not kept.exists()
    monkeypatch.setattr(sampling, "SOBOL_CACHE_POINTS", 1000)
    parts = np.concatenate(list(sampling.unit_blocks("sobol", 3000, 3, 5, 700)))
    np.testing.assert_array_equal(parts, expected)


def test_shipped_configs_load():
    root = Path(__file__).resolve().parents[1] / "sweeps"
    sweeps = [p for p in root.glob("*.toml") if "[design]" not in p.read_text()]
    sizes = {p.name: len(members(load_config(p))) for p in sweeps}
    assert sizes["four_params.toml"] == 4096
    assert sizes["paper_table1.toml"] == 1
    assert all(n > 0 for n in sizes.values())
    # The design studies load with their own reader.
    from lugre_jax.studies.design import load_design

    assert load_design(root / "calibrate_paper.toml").fit == ("C",)
    assert load_design(root / "design_target.toml").adjust == "C"
