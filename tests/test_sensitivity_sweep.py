"""Sensitivities inside the sweep engine: local columns, global indices, the report."""

import json

import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.execution.executors import InProcess
from lugre_jax.studies.sweep_outputs import run_sweep
from lugre_jax.sweep import load_config

GLOBAL = """
[sweep]
method = "sobol"
n = 16
seed = 1
[params.m]
low = 50.0
high = 110.0
[params.C]
low = 0.28e-6
high = 0.42e-6
[params.E]
low = 1e8
high = 1e9
scale = "log"
[params.sigma0]
low = 1e5
high = 1e7
scale = "log"
[simulation]
t1 = 1.5
[execution]
workers = 0
[sensitivity]
metrics = ["v_plateau", "v_peak"]
global = "sobol"
"""


@pytest.fixture(scope="module")
def global_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("global")
    path = root / "global.toml"
    path.write_text(GLOBAL)
    config = load_config(path)
    return config, run_sweep(config, root / "out", executor=InProcess(), progress=False)


def test_sensitivity_columns_for_every_member(global_sweep):
    config, result = global_sweep
    table = result.table
    assert len(table) == 16 * (4 + 2)  # Saltelli's design without second order
    for metric in ("v_plateau", "v_peak"):
        for name in ("m", "C", "E", "sigma0"):
            for column in (f"d_{metric}_d_{name}", f"e_{metric}_{name}"):
                assert table[column].notna().all(), column
    # Elasticity definition, and the physics: the plateau ignores E and sigma0.
    e = table["e_v_plateau_m"]
    np.testing.assert_allclose(e, table["d_v_plateau_d_m"] * table["m"] / table["v_plateau"])
    assert table["e_v_plateau_E"].abs().max() < 1e-4
    assert table["e_v_plateau_sigma0"].abs().max() < 1e-4
    # And it matches the exact derivative of the steady state member by member.
    from lugre_jax.model.steady import elasticities

    for row in table.head(4).itertuples():
        p = lj.Params(m=row.m, C=row.C, E=row.E, sigma0=row.sigma0)
        exact = elasticities(p, ("m", "C"))
        assert row.e_v_plateau_m == pytest.approx(float(exact["m"]), abs=1e-4)
        assert row.e_v_plateau_C == pytest.approx(float(exact["C"]), abs=1e-4)


def _reference_indices(config, base_samples: int):
    """Sobol indices of the exact steady state (cheap) on a 128× larger Saltelli design."""
    import dataclasses

    import jax
    from SALib.analyze import sobol as salib_sobol

    from lugre_jax.model.steady import steady_state
    from lugre_jax.solver.batch import stack
    from lugre_jax.sweep import members
    from lugre_jax.sweep.sampling import salib_problem

    big = dataclasses.replace(config, n=base_samples)
    table = members(big)
    values = {k: table[k].to_numpy() for k in big.varied}
    v = np.asarray(jax.vmap(lambda p: steady_state(p).v)(stack(values)))
    return salib_sobol.analyze(salib_problem(big), v, calc_second_order=False, seed=0)


def test_global_indices_match_steady_state_reference(global_sweep):
    config, result = global_sweep
    analysis = json.loads((result.store.root / "global_sensitivity.json").read_text())
    plateau = analysis["sobol"][0]
    assert plateau["metric"] == "v_plateau" and plateau["computed"]
    st = dict(zip(plateau["params"], plateau["ST"], strict=True))
    assert st["E"] < 1e-3 and st["sigma0"] < 1e-3  # the plateau ignores them
    reference = _reference_indices(config, 2048)
    for i, name in enumerate(plateau["params"]):
        for key in ("S1", "ST"):
            # Within the estimator's own 95 % interval (doubled: N = 16 is small).
            slack = max(2 * plateau[f"{key}_conf"][i], 0.02)
            assert abs(plateau[key][i] - reference[key][i]) < slack, (name, key)
    dgsm = analysis["dgsm"][0]
    bound = dict(zip(dgsm["params"], dgsm["ST_upper_bound"], strict=True))
    conf = dict(zip(plateau["params"], plateau["ST_conf"], strict=True))
    for name in ("m", "C"):  # DGSM bounds the total index from above
        assert bound[name] >= st[name] - 2 * conf[name]


def test_report_writes_charts_and_tables(global_sweep, capsys):
    _, result = global_sweep
    assert cli.main(["report", str(result.store.root)]) == 0
    report = result.store.root / "report"
    for name in ["report.md", "tornado_v_plateau.png", "sobol_v_plateau.png",
                 "elasticities_v_peak.csv", "sobol_v_peak.csv"]:  # fmt: skip
        assert (report / name).exists(), name
    text = (report / "report.md").read_text()
    assert "Sobol indices of v_plateau" in text and "Elasticities of v_peak" in text


def test_steady_command_prints_exact_elasticities(capsys):
    assert cli.main(["steady", "--set", "m=90", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["v_plateau"] == pytest.approx(float(lj.steady_state(lj.Params(m=90.0)).v))
    assert out["elasticities"]["E"] == 0.0
    # v ≈ C/A2·sqrt(...): the throttle elasticity is ≈ 1, the area's ≈ -3/2.
    assert out["elasticities"]["C"] == pytest.approx(1.0, abs=0.01)
    assert out["elasticities"]["A2"] == pytest.approx(-1.5, abs=0.01)


@pytest.mark.parametrize(
    "extra, expected",
    [
        ('metrics = ["v_plato"]', "did you mean 'v_plateau'"),
        ('wrt = ["sigma_0"]', "did you mean 'sigma0'"),
        ('global = "morris"', "sensitivity.global"),
        ("bogus = 1", "sensitivity.bogus"),
    ],
)
def test_bad_sensitivity_config(tmp_path, capsys, extra, expected):
    text = GLOBAL.replace('metrics = ["v_plateau", "v_peak"]\nglobal = "sobol"', extra)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert expected in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_global_needs_power_of_two_and_sobol(tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(GLOBAL.replace("n = 16", "n = 24"))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o1")]) == 2
    assert "power of 2" in capsys.readouterr().err
    path.write_text(GLOBAL.replace('method = "sobol"', 'method = "random"'))
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o2")]) == 2
    assert "needs method = 'sobol'" in capsys.readouterr().err


def test_derivatives_of_an_undefined_metric_are_nan(tmp_path):
    # A heavy load on a soft oil ends a short stroke (stop_fraction 0.3) before its
    # velocity settled: no plateau, so no derivative of it either (NaN, not the zero
    # tangent of the solve's `where`), while its peak and its neighbours' plateaus keep
    # finite derivatives.
    (tmp_path / "members.csv").write_text(
        "m,C,E,sigma0\n70,0.30e-6,4e8,1e6\n120,0.33e-6,3e7,1e6\n60,0.30e-6,1e9,1e5\n"
    )
    (tmp_path / "s.toml").write_text(
        '[sweep]\nmethod = "table"\nfile = "members.csv"\n'
        "[simulation]\nt1 = 1.0\nstop_fraction = 0.3\ngates = [[0.02, 0.05]]\n"
        "[execution]\nworkers = 0\n"
        '[sensitivity]\nmetrics = ["v_plateau", "v_peak"]\n'
    )
    config = load_config(tmp_path / "s.toml")
    table = run_sweep(config, tmp_path / "out", executor=InProcess(), progress=False).table
    table = table.sort_values("m").reset_index(drop=True)
    assert list(table["status"]) == ["ok", "ok", "end_of_stroke"]
    stroke = table.loc[2]
    assert np.isnan(stroke["v_plateau"])
    for name in ("m", "C", "E", "sigma0"):
        assert np.isnan(stroke[f"d_v_plateau_d_{name}"])
        assert np.isnan(stroke[f"e_v_plateau_{name}"])
        assert np.isfinite(stroke[f"d_v_peak_d_{name}"])
        assert table.loc[:1, f"d_v_plateau_d_{name}"].notna().all()
    assert stroke["d_v_peak_d_m"] > 0  # a heavier load peaks faster


def test_report_names_every_file_it_writes(global_sweep, capsys):
    _, result = global_sweep
    assert cli.main(["report", str(result.store.root)]) == 0
    line = capsys.readouterr().out.strip()
    report = result.store.root / "report"
    assert line.startswith(f"wrote {report}/: ")
    named = set(line.split(": ", 1)[1].split(", "))
    assert {"report.md", "tornado_v_plateau.png", "sobol_v_plateau.png"} <= named
    assert named <= {p.name for p in report.iterdir()}
