"""The plateau's linear stability against an independent reference: the NumPy twin's
Jacobian by finite differences at the exact plateau, and `numpy.linalg.eigvals`."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import lugre_jax as lj
from lugre_jax.model import reference
from lugre_jax.model.names import DEFAULTS, PARAM_NAMES
from lugre_jax.model.stability import plateau_stability, routh_hurwitz
from lugre_jax.model.steady import stability_elasticities, steady_state
from lugre_jax.solver.batch import run_batch, stack
from lugre_jax.solver.sensitivity import run_batch_with_jacobian

# The issue's table, m = 80 kg: stable, stable, unstable, unstable at x = 0 (V = V0).
POINTS = ((3.4e-7, True), (3e-8, True), (1e-8, False), (3e-9, False))


def _reference(C, plateau_oracle, x=0.0):
    """(margin, frequency, eigenvalues) from the twin at the plateau by bisection."""
    p = lj.Params(C=C, m=80.0)
    v = float(plateau_oracle(80.0, C))
    g = DEFAULTS["Fc"] + (DEFAULTS["Fs"] - DEFAULTS["Fc"]) * np.exp(-((v / p.vs) ** p.n))
    y = (x, v, g / p.sigma0, (p.A2 * v / C) ** 2)
    eig = np.linalg.eigvals(reference.jacobian(p, y))
    pair = eig[np.abs(eig.imag) > 0]
    return -eig.real.max(), np.abs(pair.imag).max() / (2 * np.pi), eig


@pytest.mark.parametrize(("C", "stable"), POINTS)
def test_margin_and_frequency_match_the_numpy_twin(C, stable, plateau_oracle):
    margin, frequency, eig = _reference(C, plateau_oracle)
    s = lj.steady_state(lj.Params(C=C, m=80.0))
    # 1e-6: the finite differences are good to ~1e-10 of the Jacobian's entries, the
    # margin is the small real part of a pair of ~134 rad/s.
    assert float(s.stability_margin) == pytest.approx(margin, rel=1e-6)
    assert float(s.judder_frequency) == pytest.approx(frequency, rel=1e-6)
    by_imag = lambda e: e[np.argsort(e.imag)]  # noqa: E731 - a pair's real parts tie
    assert by_imag(np.asarray(s.eigenvalues)) == pytest.approx(by_imag(eig), rel=1e-6)
    assert bool(s.stable) is stable
    assert (float(s.stability_margin) > 0) is stable
    zeta = float(s.damping_ratio)
    assert zeta == pytest.approx(margin / np.hypot(margin, 2 * np.pi * frequency), rel=1e-6)


def test_margin_grows_along_the_stroke_where_the_issue_says(plateau_oracle):
    # At x = 0.05 m the oil volume is 75 % of V0: C = 3e-9 becomes (barely) stable.
    p = lj.Params(C=3e-9, m=80.0)
    s = steady_state(p)
    at = plateau_stability(p, s.v, s.z, s.p2, x=0.05)
    margin, _, _ = _reference(3e-9, plateau_oracle, x=0.05)
    assert float(at.stability_margin) == pytest.approx(margin, rel=1e-6)
    assert 0 < margin < 0.01 and float(s.stability_margin) < 0


def test_routh_hurwitz_is_the_sign_of_the_roots():
    rng = np.random.default_rng(3)
    for _ in range(200):
        roots = rng.normal(size=3) + 0j
        roots[1:] = roots[1] + 1j * abs(rng.normal()) * np.array([1, -1])
        a2, a1, a0 = np.poly(roots)[1:].real
        assert bool(routh_hurwitz(a2, a1, a0)) == bool(np.all(roots.real < 0))


@pytest.mark.parametrize("C", [3e-8, 1e-8])
def test_stability_elasticities_match_central_differences(C):
    p = lj.Params(C=C, m=80.0)
    exact = stability_elasticities(jax.tree.map(jnp.asarray, p), PARAM_NAMES)
    base = {k: float(getattr(steady_state(p), k)) for k in exact}
    h = 1e-5
    for name in ("m", "C", "E", "sigma0", "sigma1", "sigma2", "Fs", "Fc", "vs", "n", "A2",
                 "V0", "g", "m0"):
        value = float(getattr(p, name))
        up, down = (steady_state(p.replace(**{name: value * (1 + s * h)})) for s in (1, -1))
        for key, e in exact.items():
            fd = (float(getattr(up, key)) - float(getattr(down, key))) / (2 * h) / base[key]
            assert float(e[name]) == pytest.approx(fd, rel=1e-4, abs=1e-6), (key, name)


def test_sweep_metrics_are_the_plateaus_with_its_derivatives():
    members = {"C": np.array([3.4e-7, 3e-8, 1e-8]), "m": np.array([80.0, 80.0, 90.0])}
    params = stack(members)
    settings = lj.SolverSettings(t1=0.05)
    out = run_batch_with_jacobian(params, settings, ("stability_margin",), ("C", "E"))
    plain = run_batch(params, settings)
    for i in range(3):
        p = lj.Params(C=members["C"][i], m=members["m"][i])
        s = steady_state(p)
        assert float(out["stability_margin"][i]) == float(plain["stability_margin"][i])
        assert float(out["stability_margin"][i]) == pytest.approx(float(s.stability_margin),
                                                                  rel=1e-12)
        assert float(plain["judder_frequency"][i]) == pytest.approx(float(s.judder_frequency),
                                                                    rel=1e-12)
        e = stability_elasticities(jax.tree.map(jnp.asarray, p), ("C", "E"))
        for name in ("C", "E"):
            assert float(out[f"e_stability_margin_{name}"][i]) == pytest.approx(
                float(e["stability_margin"][name]), rel=1e-9)


def test_steady_json_reports_the_stability(capsys):
    import json

    from lugre_jax.cli import main

    assert main(["steady", "--set", "m=80", "--set", "C=1e-8", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    s = steady_state(lj.Params(C=1e-8, m=80.0))
    assert out["stable"] is False
    assert out["stability_margin"] == pytest.approx(float(s.stability_margin), rel=1e-12)
    assert len(out["eigenvalues"]) == 3
    assert set(out["stability_elasticities"]) == {"stability_margin", "judder_frequency",
                                                  "damping_ratio"}
    assert set(out["stability_elasticities"]["stability_margin"]) == set(PARAM_NAMES)


STABILITY_SWEEP = """
[sweep]
method = "grid"
[params.C]
values = [3.4e-7, 3e-8, 1e-8]
[base]
m = 80.0
[simulation]
t1 = 0.05
[execution]
workers = 0
[sensitivity]
metrics = ["stability_margin", "v_peak"]
wrt = ["C", "E", "m"]
"""


def test_a_sweep_reports_the_margin_and_its_elasticities(tmp_path):
    from lugre_jax.execution.executors import InProcess
    from lugre_jax.sweep import load_config, run_sweep

    path = tmp_path / "s.toml"
    path.write_text(STABILITY_SWEEP)
    table = run_sweep(load_config(path), tmp_path / "out", executor=InProcess(),
                      progress=False).table  # fmt: skip
    for _, row in table.iterrows():
        p = lj.Params(C=row["C"], m=80.0)
        s = steady_state(p)
        assert row["stability_margin"] == pytest.approx(float(s.stability_margin), rel=1e-12)
        assert row["judder_frequency"] == pytest.approx(float(s.judder_frequency), rel=1e-12)
        e = stability_elasticities(jax.tree.map(jnp.asarray, p), ("C", "E", "m"))
        for name in ("C", "E", "m"):
            assert row[f"e_stability_margin_{name}"] == pytest.approx(
                float(e["stability_margin"][name]), rel=1e-9)
