"""The steady-state oracle: a root of the force balance, with exact derivatives."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax.experiments import paper
from lugre_jax.model.params import PARAM_NAMES
from lugre_jax.model.steady import elasticities, residual, steady_state

IN_STEADY_STATE = ("m", "m0", "C", "Fs", "Fc", "vs", "n", "sigma2", "A2", "g")
ABSENT = ("E", "sigma0", "sigma1", "V0")


def test_root_satisfies_force_balance(table1):
    s = steady_state(table1)
    assert bool(s.converged)
    drive = (table1.m0 + table1.m) * table1.g
    assert abs(float(residual(s.v, table1))) < 1e-10 * drive
    # The pieces of the balance are consistent.
    assert float(s.friction + table1.A2 * s.p2) == pytest.approx(drive, rel=1e-12)


def test_elasticities_match_finite_differences(table1):
    exact = elasticities(jax.tree.map(jnp.asarray, table1), PARAM_NAMES)
    for name in IN_STEADY_STATE:
        value = float(getattr(table1, name))
        h = 1e-6
        up = float(steady_state(table1.replace(**{name: value * (1 + h)})).v)
        down = float(steady_state(table1.replace(**{name: value * (1 - h)})).v)
        fd = (up - down) / (2 * h) / float(steady_state(table1).v)
        assert float(exact[name]) == pytest.approx(fd, abs=1e-7, rel=1e-5), name
    for name in ABSENT:
        assert float(exact[name]) == 0.0


def test_no_sliding_state_when_load_below_coulomb(table1):
    s = steady_state(table1.replace(m=1.0, m0=1.0))  # 19.6 N < Fc = 56 N
    assert not bool(s.converged)
    assert np.isnan(float(s.v))


def test_parameter_for_reported_plateau(table1):
    c = paper.parameter_for_plateau("C", paper.REPORTED_PLATEAU, table1)
    assert float(steady_state(table1.replace(C=c)).v) == pytest.approx(0.061, rel=1e-10)
    # The throttle dominates the balance: v scales nearly like C.
    assert 1.0 < c / table1.C < 0.061 / float(steady_state(table1).v) * 1.01


def test_table1_plateau_is_not_the_reported_one(table1):
    # The honest statement of the README: Table 1 gives ~0.0518 m/s, not 0.061.
    assert float(steady_state(table1).v) == pytest.approx(0.051847, rel=1e-5)
    assert isinstance(lj.steady_state, type(steady_state))


@pytest.mark.parametrize("friction", ["coulomb", "stribeck", "dahl", "lugre"])
def test_bristle_deflection_only_where_there_are_bristles(table1, friction):
    s = steady_state(table1, friction=friction)
    assert bool(s.converged) and np.isfinite(float(s.v))
    if friction in ("coulomb", "stribeck"):  # static maps of v: no bristle state
        assert np.isnan(float(s.z))
    else:  # σ0·z is the friction force without its viscous part
        z = float(s.friction - table1.sigma2 * s.v) / table1.sigma0
        assert float(s.z) == pytest.approx(z, rel=1e-12)
        assert float(s.z) > 0


def test_steady_json_reports_no_bristles_as_null(capsys):
    import json

    from lugre_jax.cli import main

    assert main(["steady", "--friction", "coulomb", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["z_plateau"] is None
    assert out["v_plateau"] == pytest.approx(float(steady_state(lj.Params(), friction="coulomb").v))
    assert main(["steady", "--friction", "dahl", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["z_plateau"] > 0


def test_no_status_for_invalid_params():
    # Non-physical members are refused before a solve (no run could report a status for
    # them); the enum holds exactly the outcomes a solve produces.
    assert [s.label for s in lj.Status] == ["ok", "end_of_stroke", "max_steps", "nonfinite",
                                            "solver_failed"]  # fmt: skip
    with pytest.raises(lj.ParameterError):
        lj.Params(m=-1.0)
