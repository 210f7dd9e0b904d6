"""The sweep engine: same values however members are batched, nothing lost, bad configs refused."""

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
from lugre_jax.sweep import ConfigError, load_config, run_sweep
from lugre_jax.sweep.executors import InProcess, ProcessPool, _ready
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
solver = "Kvaerno3"
[execution]
chunk_size = 8
workers = 0
"""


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
    assert {p.name for p in store.plots_dir.glob("*.png")} == {
        "v_plateau_vs_params.png", "v_plateau_hist.png",
    }  # fmt: skip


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
            assert getattr(row, key) == pytest.approx(looped[key], rel=1e-10, abs=0), key
        # Unbatched code compiles to other fused kernels (other rounding), which can tip a
        # borderline step acceptance: values agree to 1e-10, step counts to a few steps.
        assert abs(row.num_steps - looped["num_steps"]) <= 0.03 * looped["num_steps"]


def test_chunking_and_ordering_do_not_change_values(reference_sweep, small_config, tmp_path):
    config = load_config(small_config.path, {"execution.chunk_size": 16, "execution.order": "none"})
    other = run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False, plots=False)
    np.testing.assert_allclose(_numeric(other.table), _numeric(reference_sweep.table), rtol=1e-12)
    assert list(other.table["status"]) == list(reference_sweep.table["status"])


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
                               rtol=1e-12)  # fmt: skip


# `_ready` returns the pid of the process that ran it: who solved each task.
def test_process_pool_gives_every_task_once_to_the_workers():
    pool = ProcessPool(2)
    try:
        pids = list(pool.map_unordered(_ready, range(7)))
    finally:
        pool.close()
    assert len(pids) == 7 and os.getpid() not in pids and pool.solved_here == 0


def test_process_pool_solves_a_few_tasks_here_without_starting_workers():
    pool = ProcessPool(2)
    count = ProcessPool.SOLVE_HERE_MAX
    pids = list(pool.map_unordered(_ready, range(count), local=lambda task: True))
    pool.close()
    assert pids == [os.getpid()] * count and not pool.describe()["workers_started"]


def test_process_pool_solves_the_first_task_here_then_starts_workers():
    pool = ProcessPool(2)
    count = 3 * ProcessPool.SOLVE_HERE_MAX
    try:
        pids = list(pool.map_unordered(_ready, range(count), local=lambda task: True))
    finally:
        pool.close()
    # The first task (on a cold cache: the compile, shared through the export) is always
    # solved here; the rest by whoever is free. This process is one of the 2 workers.
    assert len(pids) == count and pids[0] == os.getpid()
    described = pool.describe()
    assert described["workers_started"] and described["workers_spawned"] == 1
    assert pool.solved_here >= 1


def test_process_pool_of_one_worker_that_can_solve_here_spawns_none():
    pool = ProcessPool(1)
    count = 3 * ProcessPool.SOLVE_HERE_MAX
    pids = list(pool.map_unordered(_ready, range(count), local=lambda task: True))
    pool.close()
    assert pids == [os.getpid()] * count and not pool.describe()["workers_started"]


def test_existing_dir_refused_without_resume(reference_sweep, small_config):
    with pytest.raises(StoreError, match="--resume"):
        run_sweep(small_config, reference_sweep.store.root, executor=InProcess(), progress=False)


def test_resume_refuses_other_config(reference_sweep, small_config):
    other = load_config(small_config.path, {"sweep.seed": 4})
    with pytest.raises(StoreError, match="different config"):
        run_sweep(other, reference_sweep.store.root, resume=True, executor=InProcess())


# The CLI as from an interactive terminal, with a pause after each chunk is saved:
# - Ctrl-C raises KeyboardInterrupt. A child inherits an *ignored* SIGINT from its parent,
#   and the test process may have one (seen in the full suite, not in this module alone:
#   the sweep then ran to the end with exit status 0);
# - the signal lands while work remains, however fast the machine solves the small chunks.
_SLOW_CLI = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
from lugre_jax.sweep import store
write = store.SweepStore.write_chunk
def slow(self, *args, **kwargs):
    write(self, *args, **kwargs)
    time.sleep(0.25)
store.SweepStore.write_chunk = slow
from lugre_jax import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def _cli(*args, slow: bool = False):
    command = [sys.executable, *(("-c", _SLOW_CLI) if slow else ("-m", "lugre_jax.cli")), *args]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)  # fmt: skip


def _wait_for_chunks(out: Path, count: int, proc, timeout: float = 240.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if len(list((out / "chunks").glob("chunk-*.parquet"))) >= count:
            return
        if proc.poll() is not None:
            raise AssertionError(f"sweep ended early: {proc.communicate()}")
        time.sleep(0.05)
    raise AssertionError("no chunk written in time")


@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGINT], ids=["kill", "ctrl-c"])
def test_resume_after_interruption(reference_sweep, small_config, tmp_path, how):
    out = tmp_path / "out"
    # Small chunks (12 of them), so the signal lands while work remains.
    args = ["sweep", small_config.path, "--out", str(out), "--no-progress", "--no-plots",
            "--chunk-size", "2"]  # fmt: skip
    proc = _cli(*args, slow=True)
    _wait_for_chunks(out, 1, proc)
    proc.send_signal(how)
    _, stderr = proc.communicate(timeout=60)
    saved = len(list((out / "chunks").glob("*.parquet")))
    if how == signal.SIGINT:
        assert proc.returncode == 130 and "--resume" in stderr, stderr
    assert not (out / "results.parquet").exists()
    assert 1 <= saved < 12
    # Chunk files are whole (atomic rename): every saved one reads back.
    for f in (out / "chunks").glob("*.parquet"):
        assert len(pd.read_parquet(f)) == 2
    assert cli.main([*args, "--resume"]) == 0
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(24))
    np.testing.assert_allclose(_numeric(table), _numeric(reference_sweep.table), rtol=1e-12)


def test_cli_sweep_on_workers_matches_in_process(reference_sweep, small_config, tmp_path):
    # The default executor, as a user gets it: this process compiles and exports the solve
    # on its first chunk while the second worker starts, then both take chunks.
    out = tmp_path / "out"
    proc = _cli("sweep", small_config.path, "--out", str(out), "--no-progress", "--no-plots",
                "--workers", "2", "--chunk-size", "2")  # fmt: skip
    _, stderr = proc.communicate(timeout=600)
    assert proc.returncode == 0, stderr
    described = json.loads((out / "run.json").read_text())["executor"]
    assert described["kind"] == "process-pool" and described["workers_started"]
    assert described["workers_spawned"] == 1 and described["chunks_solved_in_parent"] >= 1
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["status"]) == list(reference_sweep.table["status"])
    # Workers and this process compile under other XLA flags and equinox settings than the
    # test process (other kernels): values agree to well within the solver tolerance.
    np.testing.assert_allclose(table["v_plateau"], reference_sweep.table["v_plateau"],
                               rtol=1e-7)  # fmt: skip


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
    "bad solver": (SMALL.replace('solver = "Kvaerno3"', 'solver = "Euler"'), "simulation.solver"),
    "missing n": (SMALL.replace("n = 24\n", ""), "sweep.n"),
    "missing table file": ('[sweep]\nmethod = "table"\nfile = "nope.csv"\n', "sweep.file"),
}


@pytest.mark.parametrize("case", list(BAD_CONFIGS))
def test_bad_config_exits_2_and_writes_nothing(tmp_path, capsys, case):
    text, expected = BAD_CONFIGS[case]
    path = write(tmp_path, text)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err
    assert not out.exists()


def test_table_config_column_checks(tmp_path):
    (tmp_path / "points.csv").write_text("m,sigma_0\n80,1e6\n")
    path = write(tmp_path, '[sweep]\nmethod = "table"\nfile = "points.csv"\n')
    with pytest.raises(ConfigError, match="did you mean 'sigma0'"):
        from lugre_jax.sweep import members

        members(load_config(path))


def test_grid_members_are_the_product(tmp_path):
    from lugre_jax.sweep import members

    text = "[sweep]\nmethod='grid'\n[params.m]\nvalues=[60.0, 80.0]\n[params.C]\n" \
           "low=0.3e-6\nhigh=0.4e-6\ncount=3\n"  # fmt: skip
    table = members(load_config(write(tmp_path, text)))
    assert len(table) == 6
    assert sorted(set(table["m"])) == [60.0, 80.0]
    np.testing.assert_allclose(sorted(set(table["C"])), [0.3e-6, 0.35e-6, 0.4e-6])


def test_shipped_configs_load():
    from lugre_jax.sweep import members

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
