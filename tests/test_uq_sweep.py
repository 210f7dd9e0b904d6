"""Uncertain inputs through the engine: the summary against an independent Monte Carlo
of the exact plateau, sweeps that grow (--extend), and global indices with failed
members."""

import json
import signal
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import scipy.stats as st
from test_sweep import SMALL, _cli, _wait_for_parts

from lugre_jax import cli
from lugre_jax.execution.executors import InProcess
from lugre_jax.studies.report import write_report
from lugre_jax.studies.sweep_outputs import run_sweep
from lugre_jax.sweep import load_config, members

UNCERTAIN = """
[sweep]
method = "sobol"
n = 1024
seed = 5
[params.m]
dist = "normal"
mean = 80.0
sd = 8.0
[params.C]
dist = "truncnormal"
mean = 3.4e-7
sd = 0.3e-7
low = 2.8e-7
high = 4.0e-7
[params.Fc]
dist = "triangular"
low = 40.0
mode = 56.0
high = 70.0
[params.E]
dist = "lognormal"
median = 3e8
sigma = 0.4
[correlation]
pairs = [["m", "E", 0.6]]
[spec.v_plateau]
low = 0.045
high = 0.055
[simulation]
t1 = 1.5
[execution]
workers = 0
"""


def _write(directory: Path, text: str, name: str = "sweep.toml") -> Path:
    path = directory / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def uncertain_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("uq")
    config = load_config(_write(root, UNCERTAIN))
    return config, run_sweep(config, root / "out", executor=InProcess(), progress=False,
                             plots=False)  # fmt: skip


def test_summary_and_spec_match_a_monte_carlo_of_the_exact_plateau(uncertain_sweep,
                                                                  plateau_oracle):
    config, result = uncertain_sweep
    run = result.run
    assert run["status_counts"] == {"ok": 1024}
    rng = np.random.default_rng(123)
    draws = 100_000
    m = st.norm(80.0, 8.0).rvs(draws, random_state=rng)
    C = st.truncnorm(-2.0, 2.0, loc=3.4e-7, scale=0.3e-7).rvs(draws, random_state=rng)
    Fc = st.triang(c=16 / 30, loc=40.0, scale=30.0).rvs(draws, random_state=rng)
    v = plateau_oracle(m, C, Fc)
    oracle = {"mean": v.mean(), "sd": v.std(ddof=1),
              **{f"p{round(100 * q):02d}": np.quantile(v, q) for q in (0.01, 0.05, 0.5, 0.95,
                                                                        0.99)}}  # fmt: skip
    summary = run["summary"]["v_plateau"]
    assert summary["members"] == 1024 and summary["missing"] == {}
    for stat, value in oracle.items():
        lo, hi = summary[stat]["interval"]
        assert lo <= value <= hi or summary[stat]["value"] == pytest.approx(value, rel=0.02), stat
    inside = np.mean((v >= 0.045) & (v <= 0.055))
    spec = run["spec"]["v_plateau"]
    lo, hi = spec["interval"]
    assert lo <= inside <= hi or spec["probability"] == pytest.approx(inside, rel=0.02)
    assert spec["members"] == 1024 and spec["missing"] == {}
    # E (correlated with m, but without effect on the plateau) moves it by nothing.
    swings = {row["param"]: row for row in run["importance"]["v_plateau"]}
    assert swings["C"]["rank_correlation"] > 0.5 and swings["m"]["rank_correlation"] > 0.3
    assert abs(swings["E"]["rank_correlation"]) > 0.1  # its association through m


def test_report_shows_the_spec_and_the_statistics(uncertain_sweep, tmp_path):
    _, result = uncertain_sweep
    report = write_report(result.store.root)
    text = report.read_text()
    assert "## P(v_plateau in spec)" in text and "Which input's spread moves v_plateau" in text
    # The inputs as the config gave them: each distribution, the correlation, the spec.
    inputs = text.split("## Inputs as given")[1].split("\n## ")[0]
    for row in ("| m | kg | normal: mean 80 kg, sd 8 kg |",
                "| C | m^3/(s*Pa^0.5) | truncnormal: low 2.8e-07 m^3/(s*Pa^0.5), high 4e-07 "
                "m^3/(s*Pa^0.5), mean 3.4e-07 m^3/(s*Pa^0.5), sd 3e-08 m^3/(s*Pa^0.5) |",
                "| Fc | N | triangular: low 40 N, high 70 N, mode 56 N |",
                "| E | bar | lognormal: median 3000 bar, sigma 0.4 |",
                "| m | E | 0.6 |", "Spec: v_plateau ≥ 0.045 m/s and ≤ 0.055 m/s."):
        assert row in inputs, row
    assert "Drawn by `sobol` (seed 5), 1,024 members" in inputs
    assert (report.parent / "spec_v_plateau.png").stat().st_size > 10_000
    statistics = pd.read_csv(report.parent / "statistics.csv")
    assert "v_plateau" in set(statistics["metric"])


SOBOL = SMALL.replace("n = 24", "n = 16")


def _numeric(table: pd.DataFrame) -> np.ndarray:
    return table.drop(columns=["status", "pass"]).to_numpy(dtype=float)


@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_extend_solves_only_the_new_members(tmp_path, method):
    path = _write(tmp_path, SOBOL.replace('method = "sobol"', f'method = "{method}"'))
    config = load_config(path)
    out = tmp_path / "out"
    first = run_sweep(config, out, executor=InProcess(), progress=False, plots=False)
    grown = run_sweep(config, out, executor=InProcess(), progress=False, plots=False, extend=16)
    assert grown.run["members"] == 32 and grown.run["solved_this_run"] == 16
    table = grown.table
    assert list(table["member"]) == list(range(32))
    np.testing.assert_array_equal(_numeric(table.head(16)), _numeric(first.table))
    if method == "sobol":  # the same members as a new sweep of 32
        fresh = members(load_config(path, {"sweep.n": 32}))
        np.testing.assert_array_equal(table[["m", "C", "E"]].to_numpy(),
                                      fresh[["m", "C", "E"]].to_numpy())  # fmt: skip
    else:  # the 16 new members are a Latin hypercube of their own: one in each sixteenth
        u = (table["m"].to_numpy()[16:] - 50.0) / 60.0
        assert sorted(np.floor(u * 16).astype(int)) == list(range(16))
    assert grown.run["convergence"]["members"] == [16, 32]
    # Again: the grown sweep grows further, and a resume of the file continues it.
    again = run_sweep(config, out, executor=InProcess(), progress=False, plots=False, extend=8)
    assert again.run["members"] == 40 and again.run["solved_this_run"] == 8
    resumed = run_sweep(config, out, executor=InProcess(), progress=False, plots=False,
                        resume=True)  # fmt: skip
    assert resumed.run["solved_this_run"] == 0 and resumed.run["members"] == 40
    # The history is kept: the report's convergence figure marks each extension.
    assert again.run["convergence"]["grown_from"] == [16, 32]
    assert 16 in again.run["convergence"]["members"] and 32 in again.run["convergence"]["members"]
    text = write_report(out).read_text()
    assert "extended from 16, 32 members" in text
    if method == "lhs":  # a Latin hypercube records each extension in its config
        assert "of which 16, 8 added by `--extend`" in text


def test_killed_extend_resumes_with_every_member_once(tmp_path):
    narrow = SOBOL.replace("workers = 0", "workers = 0\nwidth = 8\nsegment = 2")
    path = _write(tmp_path, narrow)
    out = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out), "--no-progress", "--no-plots"]
    assert cli.main(args) == 0
    before = pd.read_parquet(out / "results.parquet")
    parts = len(list((out / "parts").glob("main-*.parquet")))
    proc = _cli(*args, "--extend", "24", slow=True)
    _wait_for_parts(out, parts + 1, proc)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert cli.main([*args, "--resume"]) == 0
    table = pd.read_parquet(out / "results.parquet")
    assert list(table["member"]) == list(range(40))
    np.testing.assert_array_equal(_numeric(table.head(16)), _numeric(before))
    uninterrupted = tmp_path / "whole"
    assert cli.main(["sweep", str(path), "--out", str(uninterrupted), "--no-progress",
                     "--no-plots"]) == 0  # fmt: skip
    assert cli.main(["sweep", str(path), "--out", str(uninterrupted), "--no-progress",
                     "--no-plots", "--extend", "24"]) == 0  # fmt: skip
    whole = pd.read_parquet(uninterrupted / "results.parquet")
    np.testing.assert_array_equal(_numeric(table), _numeric(whole))


@pytest.mark.parametrize("case", ["grid", "unfinished", "global", "with --resume"])
def test_extend_refusals_exit_2(tmp_path, capsys, case):
    out = tmp_path / "out"
    text = SOBOL
    if case == "grid":
        text = SOBOL.replace('method = "sobol"\nn = 16', 'method = "grid"').replace(
            "high = 110.0", "high = 110.0\ncount = 2").replace("high = 0.42e-6",
            "high = 0.42e-6\ncount = 2").replace('scale = "log"', 'scale = "log"\ncount = 2')
    path = _write(tmp_path, text)
    if case == "unfinished":
        (out / "parts").mkdir(parents=True)
        config = load_config(path)
        (out / "manifest.json").write_text(json.dumps({
            "config_sha256": config.sha256(), "members": 16, "config": config.resolved()}))
    extra = ["--resume"] if case == "with --resume" else []
    argv = ["sweep", str(path), "--out", str(out), "--no-progress", "--extend", "8", *extra]
    if case == "global":
        path.write_text(SOBOL + '\n[sensitivity]\nglobal = "sobol"\n')
    capsys.readouterr()
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    expected = {"grid": "--extend adds drawn points", "unfinished": "no finished sweep",
                "global": "cannot grow a Saltelli design",
                "with --resume": "without --resume or --replace"}[case]  # fmt: skip
    assert len(err.splitlines()) == 1 and expected in err, err


STROKE = """
[sweep]
method = "sobol"
n = 64
seed = 2
[params.m]
low = 50.0
high = 110.0
[params.C]
low = 0.28e-6
high = 0.75e-6
[params.E]
low = 3e7
high = 1e9
scale = "log"
[params.sigma0]
low = 1e5
high = 1e7
scale = "log"
[simulation]
t1 = 1.5
stop_fraction = 0.1
gates = [[0.005, 0.015]]
[execution]
workers = 0
[sensitivity]
metrics = ["v_plateau", "v_peak"]
global = "sobol"
"""


def test_global_indices_drop_the_blocks_of_failed_members(tmp_path):
    """A C range that reaches the end of a short stroke (stop_fraction 0.1) before the
    velocity settles, so without a plateau: the Saltelli blocks holding such a member are
    dropped, counted, and the indices come from the others."""
    config = load_config(_write(tmp_path, STROKE))
    result = run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False,
                       plots=False)  # fmt: skip
    table = result.table
    ended = int((table["status"] == "end_of_stroke").sum())
    assert ended > 0, "no member reached the end of the stroke: nothing was tested"
    analysis = json.loads(result.store.global_path.read_text())
    plateau = analysis["sobol"][0]
    blocks = table.sort_values("member")["v_plateau"].to_numpy().reshape(64, 6)
    dropped = int((~np.isfinite(blocks).all(axis=1)).sum())
    assert plateau["dropped_blocks"] == dropped > 0
    assert plateau["computed"] and np.all(np.isfinite(plateau["ST"]))
    # C and m move the plateau, E and σ0 do not (the exact steady state).
    total = dict(zip(plateau["params"], plateau["ST"], strict=True))
    assert total["C"] > 0.3 and abs(total["E"]) < 0.05 and abs(total["sigma0"]) < 0.05
    text = write_report(result.store.root).read_text()
    assert f"{dropped} of 64 Saltelli blocks were dropped" in text
