"""Bayesian calibration (`kind = "bayes"`): the log-density's gradient against finite
differences, recovery of known parameters from synthetic data, the outputs, bad input.

Sized for CI: one config (two inferred parameters, two gate times, t1 = 1 s) compiled
once and sampled once with 2 chains × (100 warmup + 100 draws). The 20-repeat coverage
check of the issue is `benchmarks/bayes.py --coverage` (docs/sensitivities.md)."""

import csv
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.studies import bayes
from lugre_jax.studies.bayes import chains as bayes_chains
from lugre_jax.studies.bayes import report as bayes_report
from lugre_jax.studies.design import load_design

GATES = [[0.005, 0.02], [0.02, 0.035]]  # passed by 0.7 s
TRUE = {"C": 0.36e-6, "Fc": 70.0}
NOISE_SD = 0.004  # s, of both gate times
ROWS = 4


def _config_text(data="data.csv", **design) -> str:
    extra = "".join(f"{k} = {v}\n" for k, v in design.items())
    return f"""
[design]
kind = "bayes"
data = "{data}"
chains = 2
warmup = 100
draws = 100
seed = 1
{extra}
[design.infer.C]
dist = "lognormal"
median = 0.34e-6
sigma = 0.2

[design.infer.Fc]
dist = "truncnormal"
mean = 60.0
sd = 15.0
low = 10.0
high = 150.0

[design.noise]
t_gate0 = {{ sd = {NOISE_SD} }}
t_gate1 = {{ sd = {NOISE_SD} }}

[simulation]
t1 = 0.8
gates = {GATES}
"""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """Synthetic measurements from a forward solve at the true parameters plus seeded
    noise of known sd, and the config that infers C and Fc from them."""
    root = tmp_path_factory.mktemp("bayes")
    metrics = lj.simulate(lj.Params(**TRUE), t1=0.8, gates=tuple(map(tuple, GATES)),
                          rtol=1e-10, atol=1e-10, n_save=0).metrics  # fmt: skip
    assert np.isfinite([metrics["t_gate0"], metrics["t_gate1"]]).all()
    rng = np.random.default_rng(7)
    lines = ["t_gate0,t_gate1"]
    for _ in range(ROWS):
        t0, t1 = (metrics[k] + NOISE_SD * rng.standard_normal() for k in ("t_gate0", "t_gate1"))
        lines.append(f"{t0!r},{t1!r}")
    (root / "data.csv").write_text("\n".join(lines) + "\n")
    path = root / "bayes.toml"
    path.write_text(_config_text())
    config = load_design(path)
    return root, config, bayes.Solves(config)


def test_log_density_gradient_matches_central_differences(study):
    _, config, solves = study
    logdensity, _ = bayes.log_density(config, solves)
    # Batches of the chains' size (2): the solve compiled for the sampler serves.
    value_and_grad = jax.jit(jax.vmap(jax.value_and_grad(logdensity)))
    values = jax.jit(jax.vmap(logdensity))
    rng = np.random.default_rng(3)
    # 10 points (the issue's count), in batches of the chains' size.
    points = np.concatenate([bayes.initial_positions(config, rng) for _ in range(5)])
    # A step of 1e-5 in u: its truncation error (h² f''') stays below 1e-8 of the
    # gradient. What differs is the solver's steps: autodiff holds them fixed, finite
    # differences see them move with θ; at the default rtol = 1e-6 that measured 3e-6 of
    # the gradient at most (and 3e-7 at 1e-8), under the 1e-5 the issue asks for.
    h = 1e-5
    for batch in points.reshape(5, 2, -1):
        density, grad = (np.asarray(x) for x in value_and_grad(batch))
        assert np.isfinite(density).all()
        for i in range(batch.shape[1]):
            step = np.zeros_like(batch)
            step[:, i] = h
            fd = (np.asarray(values(batch + step)) - np.asarray(values(batch - step))) / (2 * h)
            np.testing.assert_allclose(grad[:, i], fd, rtol=1e-5)


def test_a_shared_noise_is_one_sampled_sd_for_its_columns(study):
    """Columns given one `group` share one inferred sd: the density at (θ, log s) is that
    of a separate sd per column, both at s, less the second one's prior."""
    root, config, solves = study
    text = _config_text()
    configs = {}
    for name, spec in (("shared", '{ sd_prior = 0.01, group = "gates" }'),
                       ("separate", "{ sd_prior = 0.01 }")):  # fmt: skip
        path = root / f"{name}.toml"
        path.write_text(text.replace(f"{{ sd = {NOISE_SD} }}", spec))
        configs[name] = load_design(path)
    assert configs["shared"].names == ("C", "Fc", "sd_gates")
    assert configs["separate"].names == ("C", "Fc", "sd_t_gate0", "sd_t_gate1")
    z = bayes.initial_positions(configs["shared"], np.random.default_rng(5))  # 2 chains
    log_s = z[:, -1:]
    densities = {name: jax.jit(jax.vmap(bayes.log_density(c, solves)[0]))
                 for name, c in configs.items()}  # fmt: skip
    shared = np.asarray(densities["shared"](z))
    separate = np.asarray(densities["separate"](np.concatenate([z, log_s], axis=1)))
    second_prior = np.asarray(bayes.log_halfnormal_v(log_s[:, 0], 0.01))
    assert np.isfinite(shared).all()
    np.testing.assert_allclose(shared, separate - second_prior, rtol=1e-12)


def test_the_shipped_studies_load():
    """The paper's study shares one noise among its 15 times; its per-table variant has
    one per table; the same priors and data."""
    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    shared = load_design(sweeps / "bayes_paper.toml")
    tables = load_design(sweeps / "bayes_paper_tables.toml")
    priors = ("C", "Fc", "Fs", "sigma2")
    assert shared.names == (*priors, "sd_gates")
    assert tables.names == (*priors, "sd_t_gate0", "sd_t_gate1", "sd_t_gate2")
    assert shared.priors == tables.priors and shared.simulation == tables.simulation
    np.testing.assert_array_equal(shared.observations.value, tables.observations.value)


@pytest.fixture(scope="module")
def posterior(study):
    """The study sampled once (2 chains × (100 + 100)) and written to DIR."""
    root, config, solves = study
    out = root / "out"
    return bayes.run(config, out, solves), out


def test_posterior_recovers_known_parameters(posterior):
    result, _ = posterior
    # Each true value inside its 90 % interval: a 0.9² chance for the two together with
    # this seed, checked over 20 seeded repeats by `benchmarks/bayes.py --coverage`.
    for name, value in TRUE.items():
        post = result["posterior"][name]
        assert post["q05"] < value < post["q95"], (name, post)
        # 2 chains × 100 draws: R-hat to 1.05 (the 1.01 of a full run needs more draws).
        assert post["r_hat"] < 1.05 and post["ess_bulk"] > 20, (name, post)
    # The data pin C down far more tightly than its prior (sd 20 % of the median).
    assert result["posterior"]["C"]["sd"] < 0.05 * TRUE["C"]


def test_bayes_design_writes_posterior_and_report(posterior):
    result, out = posterior
    saved = json.loads((out / "design.json").read_text())
    assert saved == json.loads(json.dumps(result))
    assert saved["kind"] == "bayes" and saved["status"] in ("ok", "not_converged")
    assert set(saved["fitted"]) == {"C", "Fc"}
    for name in ("C", "Fc"):
        post = saved["posterior"][name]
        assert set(post) == {"mean", "sd", "q05", "q50", "q95", "r_hat", "ess_bulk", "ess_tail"}
        assert post["q05"] <= post["q50"] == saved["fitted"][name] <= post["q95"]
    assert saved["iterations"] == 200 and saved["gradient_evaluations"] >= 2 * 200
    assert saved["wall_seconds"] > 0 and isinstance(saved["divergences"], int)
    assert 0 < saved["solve_seconds"] < saved["sampling_seconds"]
    # not_converged exactly when R-hat > 1.01 or a divergence, and then says why.
    worst = max(p["r_hat"] for p in saved["posterior"].values())
    assert (saved["status"] == "not_converged") == (worst > 1.01 or saved["divergences"] > 0)
    assert bool(saved["problems"]) == (saved["status"] == "not_converged")
    az = bayes.arviz()
    idata = az.from_netcdf(str(out / "posterior.nc"))
    assert idata.posterior["C"].shape == (2, 100)
    assert int(idata.sample_stats["diverging"].sum()) == saved["divergences"]
    np.testing.assert_allclose(float(np.median(idata.posterior["C"])), saved["fitted"]["C"])
    for name in ("report.md", "trace.png", "pair.png", "predictive.png"):
        assert (out / "report" / name).stat().st_size > 0


def test_the_report_gives_every_quantity_its_unit(posterior):
    """report.md's table names each row's unit and shows C (3.6e-7 m^3/(s*Pa^0.5)) in
    1e-6 of it; posterior.csv keeps the SI values with their units, as design.json does
    and posterior.nc in each variable's `units`; `az.summary` with `round_to="none"` (as
    docs/sensitivities.md calls it) shows C, which its default rounding makes 0."""
    result, out = posterior
    post = result["posterior"]
    assert result["units"] == {"C": "m^3/(s*Pa^0.5)", "Fc": "N"}
    text = (out / "report" / "report.md").read_text()
    assert ("| parameter | unit | mean | sd | 5 % | median | 95 % | R-hat | ESS bulk | "
            "ESS tail |") in text  # fmt: skip
    rows = {cells[0]: cells for cells in (line.strip("| ").split(" | ")
                                          for line in text.splitlines()
                                          if line.startswith(("| C |", "| Fc |")))}  # fmt: skip
    assert rows["C"][1] == "1e-6 m^3/(s*Pa^0.5)" and rows["Fc"][1] == "N"
    for name, factor in (("C", 1e6), ("Fc", 1.0)):
        # Four significant digits of the median, in the row's unit.
        assert float(rows[name][5]) == pytest.approx(factor * post[name]["q50"], rel=1e-3)
        assert 0.1 <= float(rows[name][5]) < 1e4
    with open(out / "report" / "posterior.csv") as handle:
        table = list(csv.DictReader(handle))
    assert list(table[0]) == ["parameter", "unit", "mean", "sd", "q05", "q50", "q95", "r_hat",
                              "ess_bulk", "ess_tail"]  # fmt: skip
    for row in table:
        assert row["unit"] == result["units"][row["parameter"]]
        assert float(row["q50"]) == post[row["parameter"]]["q50"]  # SI, every digit
    az = bayes.arviz()
    idata = az.from_netcdf(str(out / "posterior.nc"))
    assert idata.posterior["C"].attrs["units"] == "m^3/(s*Pa^0.5)"
    assert idata.posterior["Fc"].attrs["units"] == "N"
    raw = az.summary(idata, var_names=["C"], round_to="none")
    assert float(raw.loc["C", "mean"]) == pytest.approx(post["C"]["mean"], rel=1e-12)
    assert float(az.summary(idata, var_names=["C"]).loc["C", "mean"]) == 0.0


def test_shown_units_scale_by_powers_of_1000(study):
    """Where four significant digits would need an exponent, a power of 1000 named in the
    unit; pressures in bar, as every report shows them."""
    _, config, _ = study
    shown = bayes_report.shown_units(config, {"C": 3.6e-7, "Fc": 70.0})
    assert shown == {"C": ("1e-6 m^3/(s*Pa^0.5)", 1e6), "Fc": ("N", 1.0)}
    assert bayes_report.shown_units(config, {"C": 3.6e-3, "Fc": 2.5e4})["Fc"] == ("1e3 N", 1e-3)
    noisy = dataclasses.replace(config, noise={c: ("sd_prior", 0.01) for c in config.noise})
    assert bayes_report.units(noisy) == {"C": "m^3/(s*Pa^0.5)", "Fc": "N", "sd_t_gate0": "s",
                                         "sd_t_gate1": "s"}  # fmt: skip
    inferred_e = dataclasses.replace(config, priors=(dataclasses.replace(config.priors[0],
                                                                         name="E"),))  # fmt: skip
    assert bayes_report.shown_units(inferred_e, {"E": 1e8}) == {"E": ("bar", 1e-5)}


def test_measurements_are_named_by_their_run_or_row(study):
    """The predictive plot's measurement axis: the paper's run within its table, a CSV
    file's line (its header is line 1)."""
    _, config, _ = study
    assert config.observations.labels == tuple(f"row {line}" for line in range(2, 6)) * 2
    sweeps = Path(__file__).resolve().parents[1] / "sweeps"
    paper = load_design(sweeps / "bayes_paper.toml").observations
    assert paper.labels == tuple(f"run {k}" for k in range(1, 6)) * 3
    assert len(paper.labels) == len(paper.value)


def test_chains_on_processes_draw_as_in_one(study, posterior):
    """Chain groups in spawned processes draw what the same groups draw in this process:
    two processes, each sampling chains 0-1 of the study (the `posterior` fixture's
    program, from the compilation cache), joined, equal its draws bit for bit."""
    _, config, _ = study
    _, out = posterior
    here = bayes.arviz().from_netcdf(str(out / "posterior.nc")).posterior
    spread = bayes_chains.sample_in_processes(config, [[0, 1], [0, 1]])
    assert spread["workers"] == 2 and spread["z"].shape == (4, 100, 2)
    draws = bayes.draws_by_name(config, spread["z"])
    for name in ("C", "Fc"):
        np.testing.assert_array_equal(draws[name][:2], here[name].values)
        np.testing.assert_array_equal(draws[name][2:], here[name].values)


def test_chain_groups(study):
    _, config, _ = study
    four = dataclasses.replace(config, chains=4, workers=2)
    assert bayes_chains.groups(4, bayes_chains.workers(four)) == [[0, 1], [2, 3]]
    assert bayes_chains.workers(dataclasses.replace(config, chains=4, workers=8)) == 4
    assert bayes_chains.groups(4, 0) == [[0, 1, 2, 3]]
    assert bayes_chains.groups(5, 2) == [[0, 1, 2], [3, 4]]
    assert bayes_chains.groups(2, 8) == [[0], [1]]


def test_non_convergence_names_what_to_change(study):
    _, config, _ = study
    ok = {"posterior": {"C": {"r_hat": 1.004}}, "divergences": 0}
    assert bayes.convergence_problems(config, ok) == []
    bad = {"posterior": {"C": {"r_hat": 1.004}, "Fc": {"r_hat": 1.02}}, "divergences": 3}
    rhat, divergences = bayes.convergence_problems(config, bad)
    assert "R-hat 1.020" in rhat and "raise warmup (now 100)" in rhat
    assert "3 divergent" in divergences and "raise target_accept" in divergences
    nan = {"posterior": {"C": {"r_hat": float("nan")}}, "divergences": 0}
    assert len(bayes.convergence_problems(config, nan)) == 1


def test_trajectory_data_are_the_model_samples_interpolated(tmp_path):
    """A measured trajectory (t, x) is compared with the model's x interpolated at t."""
    times = np.array([0.05, 0.1234, 0.3, 0.45, 0.8])
    lines = ["m,t,x"] + [f"{m},{t},0.0" for m in (80.0, 95.0) for t in times]
    (tmp_path / "traj.csv").write_text("\n".join(lines) + "\n")
    text = (
        _config_text(data="traj.csv")
        .replace("t_gate0 = { sd = 0.004 }\nt_gate1 = { sd = 0.004 }", "x = { sd = 1e-4 }")
        .replace("[simulation]\n", "[simulation]\nn_save = 2001\n")
    )
    (tmp_path / "b.toml").write_text(text)
    config = load_design(tmp_path / "b.toml")
    assert config.observations.n_conditions == 2
    predicted = np.asarray(jax.jit(bayes.predictor(config))(np.array([0.35e-6, 60.0])))
    for k, m in enumerate((80.0, 95.0)):
        reference = lj.simulate(lj.Params(m=m, C=0.35e-6, Fc=60.0), t1=0.8, n_save=16001,
                                gates=tuple(map(tuple, GATES)))  # fmt: skip
        exact = np.interp(times, reference.trajectory["t"], reference.trajectory["x"])
        # Linear interpolation between samples 0.4 ms apart: |x''| ≤ 1 m/s² gives 2e-8 m.
        np.testing.assert_allclose(predicted[k * len(times):(k + 1) * len(times)], exact,
                                   atol=1e-7)  # fmt: skip


@pytest.mark.parametrize(
    "edit, expected",
    [
        (
            lambda t: t.replace("[design.infer.Fc]", "[design.infer.Fcc]"),
            "design.infer.Fcc: unknown parameter (did you mean 'Fc'?)",
        ),
        (
            lambda t: t.replace("median = 0.34e-6", "mean = 0.34e-6"),
            "design.infer.C.mean: is not a key of dist = 'lognormal'",
        ),
        (
            lambda t: t.replace('dist = "lognormal"', 'dist = "lognorm"'),
            "design.infer.C.dist: unknown value 'lognorm'",
        ),
        (lambda t: t.replace("chains = 2", "chains = 0"), "design.chains: must be at least 1"),
        (
            lambda t: t.replace("chains = 2", "chains = 2\nworkers = -1"),
            "design.workers: must be 0 (this process) or a number of processes, got -1",
        ),
        (lambda t: t.replace("t_gate1 = { sd = 0.004 }\n", ""), "design.noise.t_gate1: is missing"),
        (
            lambda t: t.replace('data = "data.csv"', 'data = "trajectory.csv"'),
            "a column t needs a column x or v",
        ),
        (lambda t: t.replace('data = "data.csv"', 'data = "missing.csv"'), "file not found"),
        (
            lambda t: t.replace("t_gate0 = { sd = 0.004 }", "t_gate0 = { sd = -1.0 }"),
            "design.noise.t_gate0.sd: must be positive",
        ),
        (
            lambda t: t.replace("t_gate0 = { sd = 0.004 }", 't_gate0 = { sd = 0.004, group = "g" }')
            .replace("t_gate1 = { sd = 0.004 }", 't_gate1 = { sd = 0.005, group = "g" }'),
            "design.noise.t_gate1: shares the noise 'g' with t_gate0",
        ),
        (  # a group named after a column holds that column too
            lambda t: t.replace("t_gate1 = { sd = 0.004 }", "t_gate1 = { sd = 0.005 }")
            .replace("t_gate0 = { sd = 0.004 }", 't_gate0 = { sd = 0.004, group = "t_gate1" }'),
            "design.noise.t_gate1: shares the noise 't_gate1' with t_gate0",
        ),
        (
            lambda t: t.replace("t_gate0 = { sd = 0.004 }", "t_gate0 = { sd = 0.004, group = 3 }"),
            "design.noise.t_gate0.group: must be a name",
        ),
        (
            lambda t: t.replace("t_gate0 = { sd = 0.004 }", "t_gate0 = { sd = 0.004, sdd = 1 }"),
            "design.noise.t_gate0: must be { sd = VALUE }",
        ),
        (
            lambda t: t.replace("sd = 15.0", "sd = 15.0\nmode = 3.0"),
            "design.infer.Fc.mode: is not a key of dist = 'truncnormal'",
        ),
    ],
)
def test_bad_bayes_input_exits_2(tmp_path, capsys, edit, expected):
    (tmp_path / "data.csv").write_text("t_gate0,t_gate1\n0.36,0.54\n")
    (tmp_path / "trajectory.csv").write_text("t,t_gate0\n0.1,0.36\n")
    path = tmp_path / "bad.toml"
    path.write_text(edit(_config_text()))
    assert cli.main(["design", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert expected in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "out").exists()
