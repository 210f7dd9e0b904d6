"""The CVODES peer's forward sensitivities, and its sweep script (`lugre_jax.peers`)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from lugre_jax.peers import cvodes, cvodes_sweep
from lugre_jax.sweep import load_config, sampling

REPO = Path(__file__).resolve().parents[1]
WRT = ("m", "C", "E", "sigma0")
# Corners of the four-parameter ranges and Table 1: the first (heavy, slow throttle, soft oil
# and bristles) is the slowest to settle; none reaches the end of the stroke by t = 2.5 s.
MEMBERS = {
    "m": np.array([120.0, 82.0, 40.0, 40.0]),
    "C": np.array([0.25e-6, 0.337e-6, 0.45e-6, 0.25e-6]),
    "E": np.array([3e7, 1e8, 1e9, 3e7]),
    "sigma0": np.array([1e5, 5e6, 1e7, 1e5]),
}

CONFIG = """
[sweep]
method = "sobol"
n = 8

[params.m]
low = 40.0
high = 120.0

[params.C]
low = 0.25e-6
high = 0.45e-6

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
"""
SENSITIVITY = '\n[sensitivity]\nwrt = ["m", "C", "E", "sigma0"]\nmetrics = ["v_plateau"]\n'
COLUMNS = ["member", "m", "C", "E", "sigma0", "v_plateau", "status", "num_steps"]


def elasticities(members, result) -> np.ndarray:
    """θ/v·dv/dθ, shape (N, len(WRT)), from `solve_members_sensitivity`'s output."""
    theta = np.stack([members[name] for name in WRT], axis=1)
    return theta / result["v_end"][:, None] * result["d_v_end"]


# t1 = 0.3 s is in the transient, where v depends strongly on all four (elasticities up to
# 4 for m and E); at 1.5 s E and σ0 matter only for the slowest member.
@pytest.mark.parametrize("t1", [0.3, 1.5])
def test_sensitivities_match_central_differences(t1):
    # At rtol = atol = 1e-12 and a relative step of 1e-4 the central differences are good to
    # about 2e-6 in elasticity units (measured: truncation O(h²) and the solver's error
    # over 2h, about tol/h, each near 1e-6); at 1e-10 with a step of 1e-5 the solver's
    # error over 2h reaches 1e-3, larger than the AD error. Hence 2e-5, 10× the worst seen.
    tol, h = 1e-12, 1e-4
    result = cvodes.solve_members_sensitivity(MEMBERS, WRT, t1=t1, rtol=tol, atol=tol)
    assert result["ok"].all() and (result["num_steps"] > 0).all()
    central = np.empty((len(MEMBERS["m"]), len(WRT)))
    for k, name in enumerate(WRT):
        up = cvodes.solve_members({**MEMBERS, name: MEMBERS[name] * (1 + h)}, t1, tol, tol)
        down = cvodes.solve_members({**MEMBERS, name: MEMBERS[name] * (1 - h)}, t1, tol, tol)
        central[:, k] = (up["v_end"] - down["v_end"]) / (2 * h * result["v_end"])
    np.testing.assert_allclose(elasticities(MEMBERS, result), central, rtol=0, atol=2e-5)


def steady_state(members) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The plateau v and its elasticities to m and C, by Newton on the force balance
    R(v) = (m0+m)·g − g(v) − σ2·v − A2·(A2·v/C)² = 0 and the implicit function theorem.

    At the plateau dz/dt = 0 makes the friction g(v) + σ2·v and the flow A2·v = C·√p2
    sets p2 (the regularizations, v_reg and p_reg, change v by less than 1e-8 relative).
    """
    p = cvodes.default_params()
    m, C = members["m"], members["C"]
    m0, g, Fs, Fc, vs, n, sigma2, A2 = (p[k] for k in ("m0", "g", "Fs", "Fc", "vs", "n",
                                                       "sigma2", "A2"))  # fmt: skip

    def residual(v):
        stribeck = np.exp(-((v / vs) ** n))
        value = (m0 + m) * g - (Fc + (Fs - Fc) * stribeck) - sigma2 * v - A2 * (A2 * v / C) ** 2
        slope = (Fs - Fc) * stribeck * n * (v / vs) ** (n - 1) / vs - sigma2
        return value, slope - 2 * A2 * (A2 / C) ** 2 * v

    v = np.full_like(m, 0.05)
    for _ in range(30):
        value, slope = residual(v)
        v = v - value / slope
    _, dR_dv = residual(v)
    dv_dm = -g / dR_dv
    dv_dC = -(2 * A2 * (A2 * v) ** 2 / C**3) / dR_dv
    return v, m / v * dv_dm, C / v * dv_dC


def test_settled_sensitivities_match_the_steady_state():
    tol = 1e-10
    result = cvodes.solve_members_sensitivity(MEMBERS, WRT, t1=2.5, rtol=tol, atol=tol)
    stroke = cvodes.default_params()["V0"] / cvodes.default_params()["A2"]
    assert (result["x_end"] < 0.95 * stroke).all()  # still moving freely at t1
    v, e_m, e_C = steady_state(MEMBERS)
    e = elasticities(MEMBERS, result)
    # Measured: 4e-7 for the slowest member, 1e-8 or less for the others.
    np.testing.assert_allclose(result["v_end"], v, rtol=1e-6)
    np.testing.assert_allclose(e[:, 0], e_m, rtol=0, atol=1e-5)
    np.testing.assert_allclose(e[:, 1], e_C, rtol=0, atol=1e-5)
    np.testing.assert_allclose(e[:, 2:], 0.0, rtol=0, atol=1e-5)


@pytest.fixture
def configs(tmp_path) -> tuple[Path, Path]:
    plain, with_sensitivity = tmp_path / "plain.toml", tmp_path / "sensitivity.toml"
    plain.write_text(CONFIG)
    with_sensitivity.write_text(CONFIG + SENSITIVITY)
    return plain, with_sensitivity


def test_sweep_script_writes_results_in_member_order(configs, tmp_path, capsys):
    plain, with_sensitivity = configs
    argv = ["--out", str(tmp_path / "plain"), "--processes", "2"]
    assert cvodes_sweep.main([str(plain), *argv]) == 0
    assert "8 members" in capsys.readouterr().out
    plain_table = table = pq.read_table(tmp_path / "plain" / "results.parquet").to_pandas()
    assert list(table.columns) == COLUMNS
    (block,) = sampling.blocks(load_config(plain))
    np.testing.assert_array_equal(table["member"], np.arange(8))
    for name in ("m", "C", "E", "sigma0"):
        np.testing.assert_array_equal(table[name], block[name])
    assert (table["status"] == "ok").all() and (table["num_steps"] > 0).all()
    serial = cvodes.solve_members({k: block[k] for k in WRT}, t1=1.5, rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(table["v_plateau"], serial["v_end"], rtol=1e-12)

    out = tmp_path / "sensitivity"
    argv = [str(with_sensitivity), "--out", str(out), "--processes", "2", "--sensitivity"]
    assert cvodes_sweep.main(argv) == 0
    table = pq.read_table(out / "results.parquet").to_pandas()
    assert list(table.columns) == COLUMNS + [f"d_v_plateau_d_{name}" for name in WRT]
    np.testing.assert_array_equal(table["member"], np.arange(8))
    serial = cvodes.solve_members_sensitivity({k: block[k] for k in WRT}, WRT, t1=1.5)
    derivatives = table[[f"d_v_plateau_d_{name}" for name in WRT]].to_numpy()
    np.testing.assert_allclose(derivatives, serial["d_v_end"], rtol=1e-12, atol=1e-30)
    np.testing.assert_allclose(table["v_plateau"], serial["v_end"], rtol=1e-12)
    # The solve with sensitivities takes other steps than the plain one (measured: v within
    # 1e-6 relative at rtol = atol = 1e-7).
    np.testing.assert_allclose(table["v_plateau"], plain_table["v_plateau"], rtol=1e-5)

    # --sensitivity on a config without a [sensitivity] table is a usage error.
    assert cvodes_sweep.main([str(plain), "--out", str(out), "--sensitivity"]) == 2
    assert "[sensitivity]" in capsys.readouterr().err


def test_sweep_script_runs_without_jax(configs, tmp_path):
    plain, with_sensitivity = configs
    # A `jax` package first on the path that records its import: any import of JAX, in the
    # script's process or in its spawned workers (they inherit the environment), shows.
    trap = tmp_path / "trap" / "jax"
    trap.mkdir(parents=True)
    marker = tmp_path / "jax_was_imported"
    trap.joinpath("__init__.py").write_text(
        f"open({str(marker)!r}, 'a').write('imported')\nraise ImportError('no JAX here')\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(trap.parent), str(REPO)])}
    command = [sys.executable, "-m", "lugre_jax.peers.cvodes_sweep", str(with_sensitivity),
               "--out", str(tmp_path / "run"), "--processes", "2", "--sensitivity"]  # fmt: skip
    done = subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert not marker.exists()
    assert len(pq.read_table(tmp_path / "run" / "results.parquet")) == 8

    wrapper = ("import sys\nfrom lugre_jax.peers.cvodes_sweep import main\n"
               "rc = main(sys.argv[1:])\nprint('jax' in sys.modules)\nsys.exit(rc)")  # fmt: skip
    command = [sys.executable, "-c", wrapper, str(plain), "--out", str(tmp_path / "wrapped")]
    done = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == "False"
