"""The `lugre-jax` command: round trips and clear errors for bad input."""

import json

import numpy as np
import pandas as pd
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.experiments import paper


def test_simulate_json_round_trip(capsys):
    assert cli.main(["simulate", "--set", "m=90", "--set", "C=3.5e-7", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    exact = float(lj.steady_state(lj.Params(m=90.0, C=3.5e-7)).v)
    assert metrics["status"] == "ok" and metrics["settled"] is True
    assert metrics["v_plateau"] == pytest.approx(exact, rel=2e-5)
    for key in ["v_peak", "t_peak", "p2_peak", "p2_plateau", "F_plateau", "x_end", "t_settle",
                "num_steps"]:  # fmt: skip
        assert key in metrics


def test_simulate_writes_csv_and_plot(tmp_path, capsys):
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    assert cli.main(["simulate", "--t1", "1.0", "--out", str(csv), "--plot", str(png)]) == 0
    table = pd.read_csv(csv)
    assert list(table.columns) == ["t", "x", "v", "a", "z", "p2", "F", "Q"]
    assert table["t"].iloc[-1] == pytest.approx(1.0)
    # Internal consistency of the derived columns: x is the integral of v, Q = C·√p2.
    t, v = table["t"].to_numpy(), table["v"].to_numpy()
    x_trapz = np.concatenate([[0.0], np.cumsum(np.diff(t) * 0.5 * (v[1:] + v[:-1]))])
    assert np.abs(x_trapz - table["x"]).max() < 1e-6
    late = table["t"] > 0.5
    q = lj.Params().C * np.sqrt(table.loc[late, "p2"])
    np.testing.assert_allclose(table.loc[late, "Q"], q, rtol=1e-8)
    assert png.stat().st_size > 10_000


@pytest.mark.parametrize(
    "args, expected",
    [
        (["--set", "mm=3"], "unknown parameter 'mm' (did you mean 'm'?)"),
        (["--set", "sigma_0=1e6"], "did you mean 'sigma0'?"),
        (["--set", "m=-5"], "m must be positive, got -5"),
        (["--set", "C=0"], "C must be positive"),
        (["--set", "E=-1e8"], "E must be positive"),
        (["--set", "V0=0"], "V0 must be positive"),
        (["--set", "n=0"], "n must be positive"),
        (["--set", "Fc=200"], "Fc must not exceed Fs"),
        (["--set", "m=nan"], "m must be finite"),
        (["--set", "m"], "malformed assignment 'm'"),
        (["--set", "m=abc"], "'abc' is not a number"),
        (["--t1", "-1"], "--t1: must be a positive number"),
    ],
)
def test_simulate_bad_input_is_one_line_exit_2(capsys, args, expected):
    assert cli.main(["simulate", *args]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert len(captured.err.strip().splitlines()) == 1 and expected in captured.err


def test_params_replace_suggests_names():
    with pytest.raises(lj.ParameterError, match="did you mean 'Fs'"):
        lj.Params().replace(fs=1.0)


def test_reproduce_writes_figures_and_tables(tmp_path, capsys):
    out = tmp_path / "paper"
    assert cli.main(["reproduce", "--out", str(out)]) == 0
    for name in ["fig6_acceleration.png", "fig7_velocity.png", "comparison.md", "comparison.csv"]:
        assert (out / name).exists(), name
    table = pd.read_csv(out / "comparison.csv")
    plateau = table[table["quantity"].str.startswith("plateau")]
    exact = 1e3 * float(lj.steady_state(lj.Params()).v)
    assert plateau["model"].iloc[0] == pytest.approx(exact, rel=1e-5)
    assert plateau["model"].iloc[1] == pytest.approx(1e3 * paper.REPORTED_PLATEAU, rel=1e-5)
    # Measured gate statistics are those of Tables 2-4.
    gates = table[table["quantity"].str.startswith("gate time") & (table.index < 8)]
    means = [np.mean(paper.MEASURED_TIMES[k]) for k in ("beginning", "middle", "end")]
    np.testing.assert_allclose(gates["paper"], means)
    # At the plateau, the gate time is the 60 mm over the plateau velocity.
    np.testing.assert_allclose(gates["model"], 60.0 / exact, rtol=2e-3)


def test_public_names_survive_submodule_imports():
    """`lugre_jax` resolves its names lazily (PEP 562); importing every submodule must not
    shadow a public function by a module of the same name."""
    import importlib
    import pkgutil

    import lugre_jax as lj

    for info in pkgutil.walk_packages(lj.__path__, "lugre_jax."):
        if not info.name.endswith("dask_executor"):  # distributed: slow, and not a name
            importlib.import_module(info.name)
    for name in lj.__all__:
        value = getattr(lj, name)
        assert not isinstance(value, type(lj)), name
    assert callable(lj.simulate) and callable(lj.steady_state)


def test_command_exits_with_mains_code_and_flushed_output(tmp_path):
    """`lugre-jax` (`cli.run`) exits at once after `main`, skipping the interpreter's
    teardown: its exit code is main's, and what it printed to pipes arrives."""
    import subprocess
    import sys

    def command(*args):
        return subprocess.run([sys.executable, "-m", "lugre_jax.cli", *args],
                              capture_output=True, text=True, timeout=120)  # fmt: skip

    helped = command("--help")
    assert helped.returncode == 0 and "usage: lugre-jax" in helped.stdout
    refused = command("sweep", str(tmp_path / "missing.toml"), "--out", str(tmp_path / "o"))
    assert refused.returncode == 2 and "file not found" in refused.stderr
    assert not (tmp_path / "o").exists()


def test_simulate_says_what_it_wrote(tmp_path, capsys):
    csv, png = tmp_path / "run.csv", tmp_path / "run.png"
    assert cli.main(["simulate", "--t1", "0.5", "--out", str(csv), "--plot", str(png)]) == 0
    out = capsys.readouterr().out
    assert f"wrote {csv}" in out and f"wrote {png}" in out
    assert cli.main(["simulate", "--t1", "0.5", "--out", str(csv), "--json"]) == 0
    captured = capsys.readouterr()
    json.loads(captured.out)  # stdout stays one JSON object
    assert f"wrote {csv}" in captured.err
