"""The classic LuGre experiments against an independent SciPy Radau solution.

The reference below is plain NumPy: the 1995 equations with the exact |v| (no
regularization) and exact Jacobians, solved by `solve_ivp(method="Radau")` at rtol 1e-10.
Only the experiment definitions (parameters, force profile) are shared with `classic.py`.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from lugre_jax.experiments import classic

P = classic.STANDARD
ZS = P.Fs / P.sigma0  # the largest steady bristle deflection [m]
MASS = classic.MASS


# --- the independent reference ------------------------------------------------------------


def _g(v):
    return P.Fc + (P.Fs - P.Fc) * np.exp(-((np.abs(v) / P.vs) ** P.n))


def _dg(v):
    u = (np.abs(v) / P.vs) ** P.n
    return -(P.Fs - P.Fc) * np.exp(-u) * P.n * np.sign(v) * np.abs(v) ** (P.n - 1) / P.vs**P.n


def _bristle(v, z):
    """(dz/dt, ∂ż/∂v, ∂ż/∂z) with the exact |v|."""
    g = _g(v)
    dz = v - P.sigma0 * np.abs(v) * z / g
    d_dv = 1 - P.sigma0 * z * (np.sign(v) * g - np.abs(v) * _dg(v)) / g**2
    return dz, d_dv, -P.sigma0 * np.abs(v) / g


def _friction(v, z):
    dz, _, _ = _bristle(v, z)
    return P.sigma0 * z + P.sigma1 * dz + P.sigma2 * v


def _mass_reference(force, dforce_dx, t_pieces, ts):
    """Mass with LuGre friction under force(t, x), from rest; solved piece by piece so
    that the kinks of a piecewise-linear force fall on piece ends. Returns samples at `ts`
    and `dense`, the continuous solution y(t)."""

    def rhs(t, y):
        x, v, z = y
        return [v, (force(t, x) - _friction(v, z)) / MASS, _bristle(v, z)[0]]

    def jac(t, y):
        x, v, z = y
        _, dzv, dzz = _bristle(v, z)
        df_dv, df_dz = P.sigma1 * dzv + P.sigma2, P.sigma0 + P.sigma1 * dzz
        return [[0, 1, 0], [dforce_dx / MASS, -df_dv / MASS, -df_dz / MASS], [0, dzv, dzz]]

    y, pieces = np.zeros(3), []
    for t0, t1 in zip(t_pieces[:-1], t_pieces[1:], strict=True):
        sol = solve_ivp(
            rhs,
            (t0, t1),
            y,
            method="Radau",
            jac=jac,
            rtol=1e-10,
            atol=[1e-13, 1e-12, 1e-15],
            dense_output=True,
        )
        assert sol.success, sol.message
        pieces.append((t1, sol.sol))
        y = sol.y[:, -1]

    def dense(t):
        t = np.atleast_1d(t)
        out = np.empty((3, t.size))
        piece = np.searchsorted([end for end, _ in pieces], t).clip(0, len(pieces) - 1)
        for k, (_, sol) in enumerate(pieces):
            if np.any(piece == k):
                out[:, piece == k] = sol(t[piece == k])
        return out

    x, v, z = dense(ts)
    return {"t": ts, "x": x, "v": v, "z": z, "F": _friction(v, z), "dense": dense}


def _crossings_up(t, y, level, dense=None):
    """Times where y rises through `level`: bracketed on samples, refined on `dense`."""
    i = np.flatnonzero((y[:-1] < level) & (y[1:] >= level))
    if dense is None:
        return t[i] + (level - y[i]) / (y[i + 1] - y[i]) * (t[i + 1] - t[i])
    return np.array([brentq(lambda s: dense(s)[1, 0] - level, t[k], t[k + 1]) for k in i])


# --- shared solves (one compiled JAX solver for all mass experiments) ---------------------


@pytest.fixture(scope="module")
def stick_slip():
    # 15 s: the first slip, the re-stick and the second slip (one full period).
    jax_run = classic.stick_slip(t1=15.0)
    k, vp = classic.STIFFNESS, classic.PULL_VELOCITY
    ref = _mass_reference(lambda t, x: k * (vp * t - x), -k, [0.0, 15.0], jax_run["t"][::10])
    return jax_run, ref


@pytest.fixture(scope="module")
def presliding():
    knots = classic.presliding_knots()
    kt, kf = np.array(knots).T
    jax_run = classic.presliding()
    ref = _mass_reference(lambda t, x: np.interp(t, kt, kf), 0.0, kt, jax_run["t"][::20])
    return jax_run, ref


BREAKAWAY_RATES = (0.3, 3.0, 30.0)  # N/s: slow, middle and fast against σ0·vs = 100 N/s


@pytest.fixture(scope="module")
def breakaway():
    out = {}
    for rate in BREAKAWAY_RATES:
        jax_run = classic.breakaway_run(rate, force_end=1.7)
        t1 = jax_run["t"][-1]
        ref = _mass_reference(lambda t, x, r=rate: r * t, 0.0, [0.0, t1], jax_run["t"][::4])
        out[rate] = jax_run, ref
    return out


# --- stick-slip ----------------------------------------------------------------------------


def test_stick_slip_onsets_and_period_match_radau(stick_slip):
    jax_run, ref = stick_slip
    level = P.vs  # the slip threshold of `classic.slip_threshold`
    summary = classic.stick_slip_summary(jax_run)
    onsets = np.array(summary["slip_onsets_s"])
    onsets_ref = _crossings_up(ref["t"], ref["v"], level, ref["dense"])
    assert onsets.size == onsets_ref.size == 2
    # The reference crossing is root-found on Radau's dense output; the JAX one is
    # interpolated linearly between samples 0.375 ms apart on a convex v(t), which alone
    # errs by ~1e-5 s. Measured agreement: 4e-6 s.
    assert np.abs(onsets - onsets_ref).max() < 5e-5
    assert abs(summary["period_s"] - np.diff(onsets_ref)[0]) < 1e-4
    # Physics: a slip starts when the spring force k·(vp·t − x) approaches Fs (between Fc
    # and Fs; the bristles yield slightly before Fs), and over one period of the limit
    # cycle the mass advances as far as the spring's end, vp·T.
    onset_force = np.array(summary["spring_force_at_onsets_N"])
    assert np.all((onset_force > P.Fc + 0.9 * (P.Fs - P.Fc)) & (onset_force <= P.Fs))
    x_onsets = ref["dense"](onsets_ref)[0]
    advance = classic.PULL_VELOCITY * np.diff(onsets_ref)[0]
    assert x_onsets[1] - x_onsets[0] == pytest.approx(advance, rel=1e-4)


def test_stick_slip_trajectory_matches_radau(stick_slip):
    jax_run, ref = stick_slip
    v_jax = np.interp(ref["t"], jax_run["t"], jax_run["v"])
    # Measured: 1.4e-6 m/s (4e-6 of the 0.37 m/s peak) and 5e-7 m, mostly the ≈ 4e-6 s
    # shift of the slip onsets; bounds with a factor ~50 of margin.
    assert np.abs(v_jax - ref["v"]).max() < 1e-4
    assert np.abs(np.interp(ref["t"], jax_run["t"], jax_run["x"]) - ref["x"]).max() < 2e-5


# --- presliding ----------------------------------------------------------------------------


def test_presliding_bounded_without_sliding(presliding):
    jax_run, ref = presliding
    summary = classic.presliding_summary(jax_run)
    # Quasi-static virgin loading with g ≈ Fs: dz/dx = 1 − σ0z/Fs, so at F = 0.95·Fs
    # x = −(Fs/σ0)·ln(1 − 0.95) ≈ 4.5e-5 m; g(v) < Fs at the presliding velocity makes it
    # slightly larger. Well below gross sliding (which would take x to metres).
    quasi_static = -ZS * np.log(1 - classic.PRESLIDING_FRACTION)
    assert summary["max_abs_x_m"] == pytest.approx(quasi_static, rel=0.05)
    # The regularized model creeps by ≈ 6e-10 m (1.3e-5 of max |x|) during a 2 s hold at
    # 0.95·Fs where the exact one rests (`classic` docstring); both solvers converged below.
    assert summary["max_abs_x_m"] == pytest.approx(np.abs(ref["x"]).max(), rel=5e-5)
    assert not summary["sliding"]
    assert summary["max_abs_v_m_s"] < 0.1 * P.vs
    assert np.abs(ref["v"]).max() < 0.1 * P.vs
    # Hysteresis: at zero applied force the displacement differs on the way down and up.
    x_hold = np.array(summary["x_at_hold_ends_m"])
    assert x_hold[0] > 0 > x_hold[1] and x_hold[2] == pytest.approx(x_hold[0], rel=1e-3)
    x_ref_hold = ref["dense"](np.array(summary["hold_end_times_s"]))[0]
    # ≈ 6e-10 m of regularization creep per hold (measured: 5.7e-10 m), with margin.
    assert np.allclose(x_hold, x_ref_hold, rtol=0, atol=2e-9)


# --- lag -----------------------------------------------------------------------------------


def _lag_reference(omega, periods=4, n=4097):
    period = 2 * np.pi / omega
    v_of = lambda t: 1.5e-3 + 1e-3 * np.cos(omega * t)
    ts = np.linspace((periods - 1) * period, periods * period, n)
    z0 = _g(v_of(0.0)) / P.sigma0
    sol = solve_ivp(
        lambda t, z: [_bristle(v_of(t), z[0])[0]],
        (0, ts[-1]),
        [z0],
        method="Radau",
        jac=lambda t, z: [[_bristle(v_of(t), z[0])[2]]],
        rtol=1e-10,
        atol=1e-6 * ZS,
        t_eval=ts,
    )
    assert sol.success
    v = v_of(ts)
    return v, _friction(v, sol.y[0]), sol.y[0]


def _gap(v, force):
    # Largest |F(v falling) − F(v rising)| at equal v: the period starts at v's maximum.
    k = int(np.argmin(v))
    grid = np.linspace(v[k], v[0], 300)[1:-1]
    fall = np.interp(grid, v[: k + 1][::-1], force[: k + 1][::-1])
    return np.abs(fall - np.interp(grid, v[k:], force[k:])).max()


def test_lag_loops_widen_with_omega_and_match_radau():
    gaps_jax, gaps_ref = [], []
    for omega in classic.LAG_OMEGAS:
        loop = classic.lag_loop(omega)
        v_ref, f_ref, z_ref = _lag_reference(omega)
        assert np.abs(loop["z"]).max() <= ZS
        gaps_jax.append(classic.loop_width(loop["v_prescribed"], loop["F"])[0])
        gaps_ref.append(_gap(v_ref, f_ref))
        f_jax = np.interp(
            np.linspace(0, 1, v_ref.size), np.linspace(0, 1, loop["F"].size), loop["F"]
        )
        # Same sample instants (8193 = 2·4096 + 1). F = σ0·z + σ1·ż magnifies an error δz by
        # about σ0 + σ1·σ0·v/g ≈ 2e5 N/m; 1e-5 N is δz ≈ 5e-11 m (3e-6 of Fs/σ0) and
        # 1e-3 of the narrowest loop's width.
        assert np.abs(f_jax - f_ref).max() < 1e-5
    assert np.allclose(gaps_jax, gaps_ref, rtol=1e-3)
    assert np.all(np.diff(gaps_ref) > 0) and np.all(np.diff(gaps_jax) > 0)
    # At ω = 1 rad/s the bristles follow v almost quasi-statically: a narrow loop about
    # the steady-state curve, an order of magnitude narrower than at 25 rad/s.
    assert gaps_ref[0] < 0.2 * gaps_ref[-1]


# --- break-away ----------------------------------------------------------------------------


def _peak_friction(traj):
    f = traj["F"]
    i = np.flatnonzero((f[1:-1] >= f[:-2]) & (f[1:-1] > f[2:]))[0] + 1
    return f[i]


def test_breakaway_falls_from_fs_towards_fc(breakaway):
    forces_jax, forces_ref = [], []
    for rate in BREAKAWAY_RATES:
        jax_run, ref = breakaway[rate]
        forces_jax.append(classic.breakaway_point(jax_run)[1])
        forces_ref.append(_peak_friction(ref))
    # The peak is flat in time (a quadratic maximum), so maxima sampled 4× coarser in the
    # reference (every 1.7e-4 N of applied force) lose little. Measured: ≤ 5e-7 N.
    assert np.allclose(forces_jax, forces_ref, rtol=0, atol=1e-5)
    assert np.all(np.diff(forces_ref) < 0)
    span = P.Fs - P.Fc
    # Slow loading: the bristles reach nearly the static level Fs.
    assert forces_ref[0] > P.Fc + 0.9 * span and forces_ref[0] < P.Fs
    # Fast loading (presliding velocity near vs): the Stribeck drop, close to Fc.
    assert forces_ref[-1] < P.Fc + 0.1 * span


def test_bristle_deflection_bounded_by_static_level(stick_slip, presliding, breakaway):
    runs = [stick_slip, presliding, *breakaway.values()]
    for jax_run, ref in runs:
        assert np.abs(jax_run["z"]).max() <= ZS * (1 + 1e-9)
        assert np.abs(ref["z"]).max() <= ZS * (1 + 1e-9)


def test_unknown_experiment_suggests_closest(tmp_path):
    with pytest.raises(ValueError, match="did you mean 'stick-slip'"):
        classic.run("stickslip", tmp_path)
    assert not any(tmp_path.iterdir())
