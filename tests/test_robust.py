"""Design under uncertainty: the closed-form case against the exact steady state, the SAA
gradients against finite differences of the whole SAA, an unreachable spec, bad input."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lugre_jax import cli
from lugre_jax.execution.executors import InProcess
from lugre_jax.studies import robust, verdicts
from lugre_jax.studies.design import load_design, run_design
from lugre_jax.sweep import members

CLOSED_FORM = """
[design]
kind = "robust"
members = 64
seed = 3
validation_members = 128
[design.vars.C]
low = 2e-7
high = 5e-7
start = 2.5e-7
[design.objective]
target = { metric = "v_plateau", stat = "mean", value = 0.05 }
[params.m]
dist = "normal"
mean = 80.0
sd = 8.0
[simulation]
t1 = 1.5
[execution]
workers = 0
"""


def _write(tmp_path: Path, text: str, name: str = "robust.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_closed_form_throttle_matches_the_steady_state(tmp_path, plateau_oracle):
    """Only m uncertain, only C chosen, mean(v_plateau) = 0.05: the C that the exact
    plateau of the same members gives (bisection on C)."""
    config = load_design(_write(tmp_path, CLOSED_FORM))
    loads = members(config.uncertainty)["m"].to_numpy()
    low, high = 2e-7, 5e-7
    for _ in range(100):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if plateau_oracle(loads, mid).mean() < 0.05 else (low, mid)
    exact = 0.5 * (low + high)
    result = run_design(config, tmp_path / "out")
    assert result["status"] == "ok", result["note"]
    assert result["design"]["C"] == pytest.approx(exact, rel=5e-3)
    assert result["objective"]["value"] == pytest.approx(0.05, rel=1e-4)
    # Out of sample: 128 new members, whose mean plateau's interval holds the target.
    lo, hi = result["validation"]["objective"]["interval"]
    assert lo < 0.05 < hi
    assert (tmp_path / "out" / "report" / "report.md").exists()


TWO_VARIABLES = """
[design]
kind = "robust"
members = 48
seed = 1
[design.vars.C]
low = 2.5e-7
high = 4.5e-7
start = 3.3e-7
[design.vars.V0]
low = 4e-4
high = 1e-3
start = 6e-4
[design.objective]
minimize = { metric = "overshoot", stat = "STAT" }
[[design.constraint]]
metric = "v_plateau"
low = 0.045
high = 0.055
probability = 0.9
[params.m]
dist = "normal"
mean = 80.0
sd = 8.0
[params.E]
dist = "lognormal"
median = 3e8
sigma = 0.5
[simulation]
t1 = 1.5
[execution]
workers = 0
"""


@pytest.fixture(scope="module")
def saa(tmp_path_factory):
    path = _write(tmp_path_factory.mktemp("saa"), TWO_VARIABLES.replace("STAT", "mean"))
    config = load_design(path)
    sample = robust.Sample(config, config.uncertainty, InProcess(), workers=0)
    return config, sample


@pytest.mark.parametrize("stat", ["mean", "sd", "mean+2sd", "p90"])
def test_saa_gradients_match_central_differences(saa, stat):
    """d(statistic)/dx and d(smoothed probability)/dx against central differences of the
    whole SAA (the same members, solved again at x ± h)."""
    config, sample = saa
    config = dataclasses.replace(config, objective=robust.Objective("minimize", "overshoot",
                                                                    stat))  # fmt: skip
    problem = robust.Problem(config, sample)
    x = np.array([0.45, 0.35])
    at = problem.evaluate(x)
    h = 1e-5
    for i in range(len(x)):
        step = np.eye(len(x))[i] * h
        plus, minus = problem.evaluate(x + step), problem.evaluate(x - step)
        fd = (plus["f"] - minus["f"]) / (2 * h)
        assert at["df_dx"][i] == pytest.approx(fd, rel=1e-4, abs=1e-8 * abs(at["f"])), (stat, i)
        fd_p = (plus["probabilities"][0] - minus["probabilities"][0]) / (2 * h)
        assert at["dp_dx"][0][i] == pytest.approx(fd_p, rel=1e-4, abs=1e-7), (stat, i)
    assert np.all(np.isfinite(at["df_dx"])) and np.all(np.isfinite(at["dp_dx"][0]))


def test_a_design_at_a_bound_is_flagged_and_the_chance_verdict_is_honest(tmp_path):
    """The smallest dead volume gives the smallest overshoot: V0 ends on its lower bound
    with d(p95 overshoot)/dV0 > 0, and design.json, its note and the report say so; each
    out-of-sample constraint carries the verdict of its own interval."""
    text = (TWO_VARIABLES.replace("STAT", "p95")
            .replace("seed = 1", "seed = 1\nmax_iterations = 12\nvalidation_members = 64"))
    result = run_design(load_design(_write(tmp_path, text)), tmp_path / "out")
    assert result["design"]["V0"] == pytest.approx(4e-4, rel=1e-3)
    flags = {flag["name"]: flag for flag in result["at_bounds"]}
    assert flags["V0"]["bound"] == "lower" and flags["V0"]["still_improves"] is True
    assert flags["V0"]["gradient"] == result["sensitivities"]["V0"]["d_statistic"] > 0
    assert "V0 at its lower bound, and the p95 of overshoot still falls that way" in result["note"]
    report = (tmp_path / "out" / "report" / "report.md").read_text()
    assert "**V0 at its lower bound, and the p95 of overshoot still falls that way" in report
    assert "| V0 | m^3 |" in report and "| C | m^3/(s*Pa^0.5) |" in report
    (constraint,) = result["validation"]["constraints"]
    verdict = verdicts.chance(constraint["probability"], constraint["interval"], 0.9)
    assert constraint["verdict"] == verdict and f"| {verdict} |" in report
    if result["status"] != "infeasible":
        assert (result["status"] == "met_in_estimate") == (verdict == verdicts.MET_IN_ESTIMATE)
        assert ("every constraint is met" in result["note"]) == (verdict == verdicts.MET)


def test_unreachable_spec_ends_infeasible_with_the_best_design(tmp_path):
    text = CLOSED_FORM + """
[[design.constraint]]
metric = "v_plateau"
low = 0.0499
high = 0.0501
probability = 0.99
"""
    text = text.replace("validation_members = 128", "validation_members = 128\nmax_iterations = 8")
    result = run_design(load_design(_write(tmp_path, text)), tmp_path / "out")
    assert result["status"] == "infeasible" and "no design within the bounds" in result["note"]
    assert 2e-7 <= result["design"]["C"] <= 5e-7
    assert result["constraints"][0]["probability"] < 0.99


BAD = {
    "unknown variable": (("[design.vars.C]", "[design.vars.CC]"), "design.vars.CC: unknown "
                         "parameter (did you mean 'C'?)"),
    "bounds reversed": (("low = 2e-7\nhigh = 5e-7", "low = 5e-7\nhigh = 2e-7"),
                        "design.vars.C: low must be below high"),
    "start outside": (("start = 2.5e-7", "start = 9e-7"), "design.vars.C.start: 9e-07 lies "
                      "outside"),
    "unknown metric": (('metric = "v_plateau", stat', 'metric = "v_plato", stat'),
                       "design.objective.target.metric: unknown value 'v_plato'"),
    "constraint metric": (("[params.m]", '[[design.constraint]]\nmetric = "speed"\nlow = 0.04\n'
                           'probability = 0.9\n[params.m]'), "design.constraint[0].metric"),
    "probability 1": (("[params.m]", '[[design.constraint]]\nmetric = "v_plateau"\nlow = 0.04\n'
                       'probability = 1.0\n[params.m]'), "design.constraint[0].probability: "
                      "must lie in (0, 1)"),
    "unknown stat": (('stat = "mean"', 'stat = "median"'), "unknown statistic 'median'"),
    "variable also uncertain": (("[params.m]", "[params.C]\nlow = 2e-7\nhigh = 3e-7\n[params.m]"),
                                "C is both a design variable and uncertain"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_robust_input_exits_2(tmp_path, capsys, case):
    (old, new), expected = BAD[case]
    assert old in CLOSED_FORM
    path = _write(tmp_path, CLOSED_FORM.replace(old, new, 1))
    assert cli.main(["design", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not (tmp_path / "out").exists()


def test_statistics_and_their_gradients_are_those_of_numpy():
    """The statistics' values against NumPy, their gradients against differences of the
    statistic along random directions of every member's value."""
    rng = np.random.default_rng(0)
    y = rng.lognormal(size=300)
    g = rng.normal(size=(300, 2))
    assert robust.statistic(y, g, "mean")[0] == pytest.approx(y.mean())
    assert robust.statistic(y, g, "sd")[0] == pytest.approx(y.std(ddof=1))
    assert robust.statistic(y, g, "p50")[0] == pytest.approx(np.median(y), rel=0.02)
    for stat in ("mean", "sd", "mean+2sd", "p95"):
        value, grad = robust.statistic(y, g, stat)
        h = 1e-6
        for k in range(2):
            plus = robust.statistic(y + h * g[:, k], g, stat)[0]
            minus = robust.statistic(y - h * g[:, k], g, stat)[0]
            assert grad[k] == pytest.approx((plus - minus) / (2 * h), rel=1e-5), stat
