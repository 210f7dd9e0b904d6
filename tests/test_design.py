"""Design studies through the solver: calibration recovers a known parameter; bad input."""

import json

import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.studies.design import load_design, run_design

GATES = [[0.02, 0.05], [0.05, 0.08]]
C_TRUE = 0.36e-6


def _calibration_text(times) -> str:
    return f"""
[design]
kind = "calibrate"
fit = ["C"]
starts = 2
max_steps = 30
[bounds.C]
low = 0.25e-6
high = 0.5e-6
[simulation]
t1 = 2.5
gates = {GATES}
[data]
times = {times}
"""


@pytest.fixture(scope="module")
def synthetic_times():
    # "Measurements" made by the model itself at a known C (an independent forward solve).
    metrics = lj.simulate(lj.Params(C=C_TRUE), t1=2.5, gates=tuple(map(tuple, GATES)),
                          n_save=501).metrics  # fmt: skip
    return [[metrics["t_gate0"]] * 3, [metrics["t_gate1"]] * 2]


def test_calibration_recovers_known_throttle(tmp_path, synthetic_times):
    path = tmp_path / "cal.toml"
    path.write_text(_calibration_text(synthetic_times))
    result = run_design(load_design(path), tmp_path / "out")
    assert result["status"] == "ok"
    assert result["fitted"]["C"] == pytest.approx(C_TRUE, rel=1e-5)
    assert result["rms_residual"] < 1e-5  # seconds
    saved = json.loads((tmp_path / "out" / "design.json").read_text())
    assert saved["fitted"] == result["fitted"] and len(saved["starts"]) == 2
    assert (tmp_path / "out" / "gate_times.png").exists()


def test_calibration_that_ends_at_a_bound_says_so(tmp_path, synthetic_times, capsys):
    """The measured times need C = 0.36e-6, above the upper bound 0.34e-6: the fit ends
    against it (the logistic map approaches a bound without reaching it), and the flag
    says that the sum of squares still falls beyond it (dcost/dC < 0 there)."""
    path = tmp_path / "cal.toml"
    path.write_text(_calibration_text(synthetic_times).replace("high = 0.5e-6", "high = 0.34e-6"))
    result = run_design(load_design(path), tmp_path / "out")
    assert 0.336e-6 < result["fitted"]["C"] <= 0.34e-6
    (flag,) = result["at_bounds"]
    assert (flag["name"], flag["bound"], flag["still_improves"]) == ("C", "upper", True)
    assert flag["gradient"] < 0
    # Against central differences of the cost through two independent solves.
    def cost(c):
        metrics = lj.simulate(lj.Params(C=c), t1=2.5, gates=tuple(map(tuple, GATES))).metrics
        model = [metrics["t_gate0"]] * 3 + [metrics["t_gate1"]] * 2
        measured = [t for times in synthetic_times for t in times]
        return sum((a - b) ** 2 for a, b in zip(model, measured, strict=True))

    c, h = result["fitted"]["C"], 1e-10
    assert flag["gradient"] == pytest.approx((cost(c + h) - cost(c - h)) / (2 * h), rel=1e-3)
    saved = json.loads((tmp_path / "out" / "design.json").read_text())
    assert saved["note"].startswith("C against its upper bound (")
    assert "of its range from it), and the sum of squared residuals still falls that way" in (
        saved["note"])
    assert cli.main(["design", str(path), "--out", str(tmp_path / "again")]) == 0
    assert "C against its upper bound" in capsys.readouterr().err


def test_target_design_meets_plateau(tmp_path):
    path = tmp_path / "target.toml"
    path.write_text("""
[design]
kind = "target"
adjust = "C"
target_v_plateau = 0.061
starts = 1
[bounds.C]
low = 0.2e-6
high = 0.6e-6
[simulation]
t1 = 1.0
""")
    result = run_design(load_design(path), tmp_path / "out")
    assert result["status"] == "ok"
    assert result["v_plateau"] == pytest.approx(0.061, rel=1e-5)
    exact = float(lj.steady_state(lj.Params(C=result["fitted"]["C"])).v)
    assert exact == pytest.approx(0.061, rel=1e-10)


def test_target_beyond_the_adjusted_bounds_is_out_of_reach(tmp_path):
    """The bounds of the adjusted parameter are honoured: a target that needs C beyond
    them is reported as out of bounds, not met with a C outside them."""
    path = tmp_path / "target.toml"
    path.write_text("""
[design]
kind = "target"
adjust = "C"
target_v_plateau = 0.061
starts = 1
[base]
C = 0.25e-6
[bounds.C]
low = 0.2e-6
high = 0.3e-6
[simulation]
t1 = 1.0
""")
    result = run_design(load_design(path), tmp_path / "out")
    assert result["status"] == "target_out_of_bounds"
    # The C that would meet it (the exact steady state) does lie beyond the bound.
    assert float(lj.steady_state(lj.Params(C=0.3e-6)).v) < 0.061


@pytest.mark.parametrize(
    "edit, expected",
    [
        (lambda t: t.replace('fit = ["C"]', 'fit = ["CC"]'), "design.fit: unknown parameter 'CC'"),
        (lambda t: t.split("[data]")[0] + "[data]\ntimes = [[], []]\n", "no measurements"),
        (lambda t: t.replace("low = 0.25e-6", "low = 0.4e-6"), "start C = 3.37e-07 lies outside"),
        (lambda t: t.replace('kind = "calibrate"', 'kind = "optimize"'), "design.kind"),
    ],
)
def test_bad_design_input_exits_2(tmp_path, capsys, synthetic_times, edit, expected):
    path = tmp_path / "bad.toml"
    path.write_text(edit(_calibration_text(synthetic_times)))
    assert cli.main(["design", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert expected in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
