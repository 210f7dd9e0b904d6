"""The `lugre-jax` command: round trips and clear errors for bad input."""

import json

import numpy as np
import pandas as pd
import pytest
from test_sweep import SMALL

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


def test_help_and_version_import_nothing_heavy():
    """`--help`, `COMMAND --help` and `--version` answer from the command modules alone:
    none of them imports JAX, NumPy, pandas or matplotlib at module level."""
    import subprocess
    import sys

    code = """
import sys
from lugre_jax import cli
for argv in (["--help"], ["sweep", "--help"], ["design", "--help"], ["worker", "--help"],
             ["--version"]):
    try:
        cli.build_parser().parse_args(argv)
    except SystemExit as exc:
        assert exc.code == 0, argv
heavy = ("jax", "numpy", "pandas", "matplotlib", "equinox", "scipy", "pyarrow")
print(sorted(m for m in sys.modules if m.split(".")[0] in heavy))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout  # fmt: skip
    assert "--set KEY=VALUE" in out and "lugre-jax 0" in out
    assert out.strip().splitlines()[-1] == "[]"


# test_sweep's small sweep, with a spec.
SPEC_SWEEP = SMALL.replace("n = 24\nseed = 3", "n = 4\nseed = 7").replace(
    "[simulation]", "[spec.v_plateau]\nlow = 0.045\nhigh = 0.06\n[simulation]")
SWEEP_SETS = {"sweep.n": 16, "params.m.low": 70.0, "spec.v_plateau.low": 0.05}


def _sweep_argv(path, out, *extra):
    sets = [a for key, value in SWEEP_SETS.items() for a in ("--set", f"{key}={value}")]
    return ["sweep", str(path), "--out", str(out), "--no-progress", "--no-plots", *sets,
            *extra]  # fmt: skip


def _spec_reference(table: pd.DataFrame, low: float, high: float) -> tuple[float, float, float]:
    """P(low ≤ v_plateau ≤ high) and its Clopper-Pearson interval, from SciPy's beta."""
    import scipy.stats as st

    values = table["v_plateau"].to_numpy()
    n = int(np.isfinite(values).sum())
    k = int(((values >= low) & (values <= high)).sum())
    lo = st.beta.ppf(0.025, k, n - k + 1) if k else 0.0
    hi = st.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
    return k / n, lo, hi


@pytest.fixture(scope="module")
def spec_sweep(tmp_path_factory):
    """A sweep run with `--set`, then grown with `--extend 8`: its config, DIR, and what
    each run printed."""
    import contextlib
    import io

    root = tmp_path_factory.mktemp("spec")
    path = root / "spec.toml"
    path.write_text(SPEC_SWEEP)
    out = root / "out"
    printed = []
    for extra in ((), ("--extend", "8")):
        buffer = io.StringIO()
        with contextlib.redirect_stdout(buffer):
            assert cli.main(_sweep_argv(path, out, *extra)) == 0
        printed.append(buffer.getvalue())
    return path, out, printed


def test_sweep_set_overrides_keys_as_the_file_would(spec_sweep):
    from lugre_jax.sweep import load_config

    path, out, _ = spec_sweep
    run = json.loads((out / "run.json").read_text())
    assert run["config"]["params"]["m"]["low"] == 70.0
    assert run["config"]["spec"]["v_plateau"]["low"] == 0.05
    extended = load_config(path, {**SWEEP_SETS, "sweep.n": 24})
    assert run["config_sha256"] == extended.sha256()  # the overrides are in the hash
    table = pd.read_parquet(out / "results.parquet")
    assert len(table) == 24 and table["m"].min() >= 70.0


def test_extend_says_new_and_in_all(spec_sweep):
    _, _, (first, grown) = spec_sweep
    assert first.splitlines()[0].startswith("16 members in ")
    assert grown.splitlines()[0].startswith("8 new, 24 in all, in ")


def test_sweep_with_a_spec_prints_its_probability(spec_sweep):
    _, out, (_, grown) = spec_sweep
    table = pd.read_parquet(out / "results.parquet")
    p, lo, hi = _spec_reference(table, 0.05, 0.06)
    (line,) = [x for x in grown.splitlines() if x.startswith("P(v_plateau in spec)")]
    assert line.startswith(f"P(v_plateau in spec) = {p:.3f}, 95 % interval {lo:.3f} to {hi:.3f}")
    assert "0.05 m/s ≤ v_plateau ≤ 0.06 m/s" in line


def test_python_errors_name_arguments_and_the_cli_its_flags(spec_sweep, capsys):
    """One refusal, in each caller's words: `resume=True` to Python, `--resume` on the
    command line."""
    from lugre_jax.errors import InputError
    from lugre_jax.execution.executors import InProcess
    from lugre_jax.sweep import StoreError, load_config, run_sweep

    path, out, _ = spec_sweep
    config = load_config(path, {**SWEEP_SETS, "sweep.n": 24})
    with pytest.raises(StoreError) as refused:
        run_sweep(config, out, executor=InProcess(), progress=False)
    message = str(refused.value)
    assert "resume=True" in message and "replace=True" in message and "--" not in message
    assert cli.main(_sweep_argv(path, out)) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "use --resume to continue it, --replace" in err
    assert "resume=True" not in err
    with pytest.raises(InputError, match="without resume=True or replace=True"):
        run_sweep(config, out, executor=InProcess(), resume=True, extend=8)


BAYES_DESIGN = """
[design]
kind = "bayes"
chains = 2
warmup = 100
draws = 1000
[design.infer.C]
dist = "lognormal"
median = 0.34e-6
sigma = 0.2
[design.noise]
t_gate0 = { sd_prior = 0.05, group = "gates" }
t_gate1 = { sd_prior = 0.05, group = "gates" }
t_gate2 = { sd_prior = 0.05, group = "gates" }
"""


@pytest.mark.parametrize(("command", "sets", "expected"), [
    ("sweep", ["sweep.nn=8"], "sweep.nn: unknown key (did you mean 'n'?)"),
    ("sweep", ["sweep.n=abc"], "sweep.n: must be a number, got 'abc'"),
    ("sweep", ["params.m=3"], "params.m: "),
    ("sweep", ["sweep.n"], "malformed override 'sweep.n'"),
    ("sweep", ["sweep.n.deep=1"], "sweep.n is not a table"),
    ("design", ["design.draw=300"], "design.draw: unknown key (did you mean 'draws'?)"),
    ("design", ["design.draws=5"], "design.draws: must be at least 10, got 5"),
    ("design", ["design.draws=true"], "design.draws: must be a number, got True"),
])  # fmt: skip
def test_a_bad_set_is_one_line_exit_2_nothing_written(tmp_path, capsys, command, sets,
                                                      expected):  # fmt: skip
    path = tmp_path / "config.toml"
    path.write_text(SPEC_SWEEP if command == "sweep" else BAYES_DESIGN)
    argv = [command, str(path), "--out", str(tmp_path / "out")]
    assert cli.main([*argv, *(a for s in sets for a in ("--set", s))]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_design_set_reaches_the_loader_with_the_files_checks(tmp_path):
    """`--set design.draws=300` is what the file saying so would be (`load_design`)."""
    from lugre_jax.studies.design import load_design

    path = tmp_path / "bayes.toml"
    path.write_text(BAYES_DESIGN)
    assert load_design(path).draws == 1000
    overridden = load_design(path, {"design.draws": 300})
    assert overridden.draws == 300 and overridden.warmup == 100 and overridden.chains == 2
    assert overridden.priors == load_design(path).priors


def test_design_set_runs_and_is_recorded(tmp_path, capsys):
    """A target design whose target comes from `--set`: met, and design.json's config
    says the value, its sha256 that of the tables as run."""
    import hashlib

    path = tmp_path / "target.toml"
    path.write_text('[design]\nkind = "target"\nadjust = "C"\ntarget_v_plateau = 0.061\n'
                    "starts = 1\n[bounds.C]\nlow = 0.2e-6\nhigh = 0.6e-6\n"
                    "[simulation]\nt1 = 1.0\n")  # fmt: skip
    out = tmp_path / "out"
    assert cli.main(["design", str(path), "--out", str(out), "--set",
                     "design.target_v_plateau=0.05"]) == 0  # fmt: skip
    saved = json.loads((out / "design.json").read_text())
    assert saved["config"]["design"]["target_v_plateau"] == 0.05
    assert saved["overrides"] == {"design.target_v_plateau": 0.05}
    text = json.dumps(saved["config"], sort_keys=True)
    assert saved["config_sha256"] == hashlib.sha256(text.encode()).hexdigest()
    exact = float(lj.steady_state(lj.Params(C=saved["fitted"]["C"])).v)
    assert exact == pytest.approx(0.05, rel=1e-8)


def test_worker_passes_unknown_options_on_and_others_refuse_them(capsys):
    """The worker's own options are parsed once, wherever they stand before a `--`; what
    it does not know goes to `dask worker`. Any other command refuses an unknown option."""
    args = cli.parse(["worker", "tcp://h:8786", "--memory-limit", "4GB", "--nworkers", "2",
                      "--", "--nworkers", "3"])  # fmt: skip
    assert args.nworkers == 2 and args.scheduler == "tcp://h:8786"
    assert [a for a in args.passed_on if a != "--"] == ["--memory-limit", "4GB", "--nworkers",
                                                        "3"]  # fmt: skip
    assert cli.main(["steady", "--memory-limit", "4GB"]) == 2
    assert "unrecognized arguments: --memory-limit 4GB" in capsys.readouterr().err
