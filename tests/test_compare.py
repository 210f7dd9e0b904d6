"""Every friction model drives the cylinder, sweeps and sensitivities alike."""

import json

import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.model.friction import MODELS
from lugre_jax.model.steady import elasticities
from lugre_jax.solver.batch import stack
from lugre_jax.solver.sensitivity import run_batch_with_jacobian


@pytest.mark.parametrize("name", sorted(MODELS))
def test_each_model_plateau_matches_its_steady_state(name):
    # Same settings as `compare` (t1 = 2 s), so the compiled solves are shared.
    p = lj.Params(m=100.0, C=0.4e-6)
    metrics = lj.simulate(p, t1=2.0, friction=name).metrics
    assert metrics["status"] == "ok"
    exact = float(lj.steady_state(p, friction=name).v)
    assert metrics["v_plateau"] == pytest.approx(exact, rel=2e-5)


def test_sensitivities_work_with_another_model():
    out = run_batch_with_jacobian(stack({"m": np.array([82.0])}),
                                  lj.SolverSettings(t1=2.0, friction="coulomb", n_save=401),
                                  ("v_plateau",), ("m", "C"))  # fmt: skip
    exact = elasticities(lj.Params(), ("m", "C"))
    # Coulomb's plateau: (m0+m)·g = Fc + σ2·v + A2·(A2·v/C)², so dlnv/dlnC ≈ 1 as for LuGre.
    assert np.isfinite(float(out["e_v_plateau_m"][0]))
    assert float(out["e_v_plateau_C"][0]) == pytest.approx(float(exact["C"]), abs=0.01)


def test_compare_writes_table_and_curves(tmp_path, capsys):
    assert cli.main(["compare", "--out", str(tmp_path)]) == 0
    table = (tmp_path / "compare.csv").read_text().splitlines()
    assert len(table) == 1 + len(MODELS)
    assert (tmp_path / "velocity.png").exists() and (tmp_path / "friction.png").exists()


def test_simulate_friction_flag_and_passivity_warning(capsys):
    assert cli.main(["simulate", "--friction", "dahl", "--json"]) == 0
    out = capsys.readouterr()
    assert json.loads(out.out)["status"] == "ok" and "warning" not in out.err
    # sigma1 far above sigma2·Fc/(Fs − Fc) = 13.5: LuGre is then not passive.
    assert cli.main(["simulate", "--set", "sigma1=100", "--json"]) == 0
    assert "warning" in capsys.readouterr().err
