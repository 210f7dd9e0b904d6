"""The classic LuGre experiments of Canudas de Wit, Olsson, Åström and Lischinsky (IEEE TAC 1995).

A unit mass with LuGre friction (`friction.LuGre`), standard parameters σ0 = 1e5 N/m,
σ1 = √1e5 N·s/m, σ2 = 0.4 N·s/m, Fc = 1 N, Fs = 1.5 N, vs = 1e-3 m/s, n = 2:

- `stick-slip`: the mass on a spring k = 2 N/m whose far end moves at 0.1 m/s;
- `presliding`: an applied force ramped to ±0.95·Fs and held: hysteresis without sliding;
- `lag`: a prescribed velocity v = 1e-3·(cos ωt + 1.5) m/s: friction-velocity loops;
- `breakaway`: a free mass under a force r·t: the break-away force against the rate r.

Velocity regularization v_reg = 1e-10 m/s (`friction.py`'s |v| → sqrt(v² + v_reg²)), not the
cylinder's 1e-6 m/s. Under a held force F below g the exact model comes to rest; the
regularized one creeps at v = v_reg·f/sqrt(1 − f²), f = σ0·z/g (dz/dt = 0 with |v|_reg):
3e-10 m/s at f = 0.95, so 6e-10 m over a 2 s hold, about 1e-5 of the 46 µm presliding
displacement (with 1e-6 m/s it would be 6 µm, a visible drift). While stuck in `stick-slip`
the mass truly creeps at k·0.1/σ0 ≈ 2e-6 m/s ≫ v_reg. Measured: from v_reg = 1e-9 to 1e-12
the slip onsets move by < 1e-7 s and the break-away forces by < 1e-10 N.

Solver: diffrax Kvaerno5 with a full Newton root finder (the Jacobian is re-evaluated every
iteration) and a PID step-size controller on scaled states. The chord method (Jacobian frozen
over a step) stalls where the mass re-sticks: ∂ż/∂v changes by 2σ0·z/g across |v| ≈ v_reg
within one step, and the step size collapses.
"""

from __future__ import annotations

import difflib
import json
from functools import partial
from pathlib import Path
from typing import NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .. import plots
from ..errors import InputError
from ..model.friction import FrictionParams, LuGre, stribeck
from ..paths import check_output_dir
from ..solver.linsolve import SmallInverse

EXPERIMENTS: tuple[str, ...] = ("stick-slip", "presliding", "lag", "breakaway")

STANDARD = FrictionParams()  # the 1995 set; v_reg = 1e-10 m/s (module docstring)
MASS = 1.0  # [kg]
STIFFNESS = 2.0  # stick-slip spring [N/m]
PULL_VELOCITY = 0.1  # stick-slip: velocity of the spring's far end [m/s]
PRESLIDING_FRACTION = 0.95  # presliding force amplitude, in units of Fs
LAG_OMEGAS = (1.0, 10.0, 25.0)  # [rad/s]
BREAKAWAY_RATES = tuple(float(r) for r in np.logspace(-1, 1.5, 11))  # [N/s]
BREAKAWAY_FORCE_END = 2.0  # applied force at the end of a break-away run [N]

RTOL = 1e-8  # on scaled states (each divided by its typical magnitude)
ATOL = 1e-8
MAX_STEPS = 200_000
N_SAVE = 40_001  # samples per mass run: ≤ 1 ms over the 40 s horizons used here
LAG_SAMPLES = 8_193  # samples of the last period of a lag run: ≤ 0.77 ms at ω = 1 rad/s
N_KNOTS = 16  # length of the piecewise-linear force profile (padded), fixed for one compile

_LUGRE = LuGre()


def _require(name: str) -> None:
    if name not in EXPERIMENTS:
        close = difflib.get_close_matches(name, EXPERIMENTS, n=1, cutoff=0.4)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise InputError(f"unknown experiment '{name}'{hint}; known: {', '.join(EXPERIMENTS)}")


# --- the two vector fields and their solves -----------------------------------------------


class Drive(NamedTuple):
    """External force on the mass: k·(v_pull·t − x) + a piecewise-linear profile f(t) [N]."""

    stiffness: jax.Array  # [N/m]
    pull_velocity: jax.Array  # [m/s]
    knots_t: jax.Array  # (N_KNOTS,) increasing times [s]
    knots_f: jax.Array  # (N_KNOTS,) forces at those times [N]


def make_drive(
    stiffness: float = 0.0,
    pull_velocity: float = 0.0,
    knots: tuple[tuple[float, float], ...] = ((0.0, 0.0), (1.0, 0.0)),
) -> Drive:
    """A `Drive` from (time, force) knots, padded to `N_KNOTS` by holding the last force."""
    times = [t for t, _ in knots]
    if len(knots) < 2 or len(knots) > N_KNOTS or np.any(np.diff(times) <= 0):
        raise InputError(f"need 2 to {N_KNOTS} knots with increasing times, got {knots}")
    pad = N_KNOTS - len(knots)
    t_last, f_last = knots[-1]
    knots_t = np.array(times + [t_last + 1.0 + i for i in range(pad)])
    knots_f = np.array([f for _, f in knots] + [f_last] * pad)
    return Drive(
        *(jnp.asarray(a, dtype=float) for a in (stiffness, pull_velocity)),
        jnp.asarray(knots_t),
        jnp.asarray(knots_f),
    )


def applied_force(t, x, drive: Drive):
    """The drive's force on the mass at time t [s] and position x [m], in N."""
    spring = drive.stiffness * (drive.pull_velocity * t - x)
    return spring + jnp.interp(t, drive.knots_t, drive.knots_f)


def _mass_rates(t, y, args):
    x, v, z = y
    params, mass, drive = args
    dz, friction = _LUGRE.rate_and_force(v, z, params)
    return (v, (applied_force(t, x, drive) - friction) / mass, dz)


def _make_solver():
    # Full Newton (see the module docstring); tolerances follow the step-size controller's.
    newton = diffrax.with_stepsize_controller_tols(optx.Newton)(linear_solver=SmallInverse())
    return diffrax.Kvaerno5(root_finder=newton)


def _solve(rates, y0, t0, t1, ts, args, scale, step_ts=None):
    """Integrate `rates` on states scaled by `scale`; physical samples at `ts`, result code."""

    def scaled(t, y, a):
        physical = tuple(yi * si for yi, si in zip(y, scale, strict=True))
        return tuple(d / si for d, si in zip(rates(t, physical, a), scale, strict=True))

    controller = diffrax.PIDController(rtol=RTOL, atol=ATOL)
    if step_ts is not None:
        controller = diffrax.ClipStepSizeController(controller, step_ts=step_ts)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(scaled),
        _make_solver(),
        t0=t0,
        t1=t1,
        dt0=None,
        y0=tuple(yi / si for yi, si in zip(y0, scale, strict=True)),
        args=args,
        saveat=diffrax.SaveAt(ts=ts),
        stepsize_controller=controller,
        max_steps=MAX_STEPS,
        throw=False,
    )
    ys = tuple(yi * si for yi, si in zip(sol.ys, scale, strict=True))
    return ys, sol.result, sol.stats["num_steps"]


@partial(jax.jit, static_argnames=("n_save",))
def _solve_mass(params, mass, drive, t1, scale, n_save):
    ts = jnp.linspace(0.0, t1, n_save)
    zero = jnp.zeros_like(jnp.asarray(t1, dtype=float))
    ys, result, steps = _solve(
        _mass_rates,
        (zero, zero, zero),
        0.0,
        t1,
        ts,
        (params, mass, drive),
        scale,
        step_ts=drive.knots_t,
    )
    return ts, ys, result == diffrax.RESULTS.successful, steps


def _lag_rates(t, y, args):
    (z,) = y
    params, omega, v_mean, v_amp = args
    v = v_mean + v_amp * jnp.cos(omega * t)
    return (_LUGRE.rate(v, z, params),)


@partial(jax.jit, static_argnames=("n_save",))
def _solve_lag(params, omega, v_mean, v_amp, periods, n_save):
    period = 2.0 * jnp.pi / omega
    t1 = periods * period
    ts = jnp.linspace(t1 - period, t1, n_save)
    v0 = v_mean + v_amp
    z0 = stribeck(v0, params) / params.sigma0  # steady state at v(0): a short transient
    ys, result, steps = _solve(
        _lag_rates,
        (z0,),
        0.0,
        t1,
        ts,
        (params, omega, v_mean, v_amp),
        (params.Fs / params.sigma0,),
    )
    return ts, ys[0], result == diffrax.RESULTS.successful, steps


def _mass_run(drive: Drive, t1: float, scale, params, mass, n_save) -> dict[str, np.ndarray]:
    ts, (x, v, z), ok, steps = _solve_mass(
        params,
        jnp.asarray(mass, dtype=float),
        drive,
        jnp.asarray(t1, dtype=float),
        tuple(jnp.asarray(s, dtype=float) for s in scale),
        n_save,
    )
    if not bool(ok):
        raise RuntimeError(f"the solver failed after {int(steps)} steps (max {MAX_STEPS})")
    friction = _LUGRE.force(v, z, params)
    out = {"t": ts, "x": x, "v": v, "F": friction, "z": z}
    out["F_applied"] = applied_force(ts, x, drive)
    return {k: np.asarray(a) for k, a in out.items()} | {"num_steps": np.asarray(steps)}


# --- the experiments: trajectories ----------------------------------------------------------


def stick_slip(
    t1: float = 30.0,
    *,
    params: FrictionParams = STANDARD,
    mass: float = MASS,
    stiffness: float = STIFFNESS,
    pull_velocity: float = PULL_VELOCITY,
    n_save: int = N_SAVE,
) -> dict[str, np.ndarray]:
    """The mass pulled from rest through a spring whose far end moves at `pull_velocity`.

    Returns samples on [0, t1] s: t, x, v, F (friction), z, x_spring (the far end [m]) and
    F_applied (the spring force [N]). Raises `RuntimeError` if the solver fails.
    """
    drive = make_drive(stiffness=stiffness, pull_velocity=pull_velocity)
    scale = (1.0, pull_velocity, params.Fs / params.sigma0)
    out = _mass_run(drive, t1, scale, params, mass, n_save)
    out["x_spring"] = pull_velocity * out["t"]
    return out


def presliding_knots(fs: float = STANDARD.Fs, fraction: float = PRESLIDING_FRACTION):
    """The presliding force profile as (time [s], force [N]) knots.

    Slow ramps (0.29 N/s) so that the presliding velocity stays far below vs: 0 → +F in 5 s,
    hold 2 s, → −F in 10 s, hold 2 s, → +F in 10 s, hold 2 s, → 0 in 5 s, hold 2 s (38 s).
    """
    f = fraction * fs
    steps = ((5.0, f), (2.0, f), (10.0, -f), (2.0, -f), (10.0, f), (2.0, f), (5.0, 0.0), (2.0, 0.0))
    knots, t = [(0.0, 0.0)], 0.0
    for duration, force in steps:
        t += duration
        knots.append((t, force))
    return tuple(knots)


def presliding(
    *,
    params: FrictionParams = STANDARD,
    mass: float = MASS,
    n_save: int = N_SAVE,
    fraction: float = PRESLIDING_FRACTION,
) -> dict[str, np.ndarray]:
    """The mass at rest under the `presliding_knots` force profile (up to ±fraction·Fs).

    Returns samples: t, x, v, F, z, F_applied. Raises `RuntimeError` if the solver fails.
    """
    knots = presliding_knots(float(params.Fs), fraction)
    zs = params.Fs / params.sigma0
    # v scale: the presliding velocity, ramp rate / (σ0·(1 − F/Fs)) ≲ 1e-4 m/s.
    return _mass_run(make_drive(knots=knots), knots[-1][0], (zs, 1e-4, zs), params, mass, n_save)


def breakaway_run(
    rate: float,
    *,
    params: FrictionParams = STANDARD,
    mass: float = MASS,
    force_end: float = BREAKAWAY_FORCE_END,
    n_save: int = N_SAVE,
) -> dict[str, np.ndarray]:
    """The free mass from rest under F_applied = rate·t [N], until F_applied = force_end.

    Returns samples: t, x, v, F, z, F_applied. Raises `RuntimeError` if the solver fails.
    """
    if not rate > 0:
        raise InputError(f"rate must be positive, got {rate}")
    t1 = force_end / rate
    drive = make_drive(knots=((0.0, 0.0), (t1, force_end)))
    zs = params.Fs / params.sigma0
    return _mass_run(drive, t1, (zs, params.vs, zs), params, mass, n_save)


def lag_loop(
    omega: float,
    *,
    params: FrictionParams = STANDARD,
    v_mean: float = 1.5e-3,
    v_amp: float = 1e-3,
    periods: int = 4,
    n_save: int = LAG_SAMPLES,
) -> dict[str, np.ndarray]:
    """z driven by the prescribed v = v_mean + v_amp·cos(ωt) [m/s]: the last of `periods`.

    Starts from the steady deflection at v(0); the bristle transient (time constant
    g/(σ0·v) ≲ 0.03 s) has died out long before the last period. Returns samples of that
    period: t, v = v_prescribed, x (= ∫v dt, m), F, z. Raises `RuntimeError` on solver failure.
    """
    if not omega > 0:
        raise InputError(f"omega must be positive, got {omega}")
    ts, z, ok, steps = _solve_lag(
        params, *(jnp.asarray(a, dtype=float) for a in (omega, v_mean, v_amp, periods)), n_save
    )
    if not bool(ok):
        raise RuntimeError(f"the solver failed after {int(steps)} steps (max {MAX_STEPS})")
    v = v_mean + v_amp * jnp.cos(omega * ts)
    x = v_mean * ts + v_amp * jnp.sin(omega * ts) / omega
    out = {"t": ts, "v": v, "v_prescribed": v, "x": x, "F": _LUGRE.force(v, z, params), "z": z}
    return {k: np.asarray(a) for k, a in out.items()} | {"num_steps": np.asarray(steps)}


# --- the experiments: key numbers -----------------------------------------------------------


def upward_crossings(t: np.ndarray, y: np.ndarray, level: float) -> np.ndarray:
    """Times where y rises through `level`, by linear interpolation between samples."""
    i = np.flatnonzero((y[:-1] < level) & (y[1:] >= level))
    return t[i] + (level - y[i]) / (y[i + 1] - y[i]) * (t[i + 1] - t[i])


def slip_threshold(params: FrictionParams = STANDARD) -> float:
    """v above which the mass counts as slipping: vs, far above the creep while stuck
    (k·v_pull/σ0 ≈ 2e-6 m/s) and far below slip speeds (≈ 0.3 m/s) [m/s]."""
    return float(params.vs)


def stick_slip_summary(traj, params: FrictionParams = STANDARD) -> dict:
    """Slip onsets (v rising through `slip_threshold`), their spacing and the period."""
    level = slip_threshold(params)
    onsets = upward_crossings(traj["t"], traj["v"], level)
    ends = upward_crossings(traj["t"], -traj["v"], -level)  # v falling through the level
    gaps = np.diff(onsets)
    return {
        "slip_threshold_m_s": level,
        "slip_onsets_s": onsets.tolist(),
        "slip_ends_s": ends.tolist(),
        "intervals_s": gaps.tolist(),
        "period_s": float(np.mean(gaps)) if gaps.size else float("nan"),
        "period_spread_s": float(np.ptp(gaps)) if gaps.size else float("nan"),
        "spring_force_at_onsets_N": np.interp(onsets, traj["t"], traj["F_applied"]).tolist(),
        "max_velocity_m_s": float(np.max(traj["v"])),
        "max_abs_z_over_Fs_sigma0": _z_ratio(traj["z"], params),
    }


def presliding_summary(traj, params: FrictionParams = STANDARD) -> dict:
    """Presliding extent: max |x|, max |v| (against vs), the displacement after each hold."""
    knots = presliding_knots(float(params.Fs))
    hold_ends = [
        t for (t, f), (_, f_prev) in zip(knots[1:], knots[:-1], strict=True) if f == f_prev
    ]
    max_v = float(np.max(np.abs(traj["v"])))
    return {
        "max_abs_x_m": float(np.max(np.abs(traj["x"]))),
        "x_range_m": [float(np.min(traj["x"])), float(np.max(traj["x"]))],
        "x_at_hold_ends_m": np.interp(hold_ends, traj["t"], traj["x"]).tolist(),
        "hold_end_times_s": hold_ends,
        "max_abs_v_m_s": max_v,
        "max_abs_v_over_vs": max_v / float(params.vs),
        "sliding": bool(max_v > float(params.vs)),
        "max_abs_z_over_Fs_sigma0": _z_ratio(traj["z"], params),
    }


def loop_width(v: np.ndarray, force: np.ndarray, n_grid: int = 201) -> tuple[float, float]:
    """(max |F_decreasing − F_increasing| at equal v [N], loop area |∮F dv| [N·m/s]).

    `v`, `force`: one period that starts at the velocity maximum, so v falls, then rises.
    """
    k = int(np.argmin(v))
    falling_v, falling_f = v[: k + 1][::-1], force[: k + 1][::-1]
    rising_v, rising_f = v[k:], force[k:]
    grid = np.linspace(v[k], min(v[0], v[-1]), n_grid)[1:-1]
    gap = np.interp(grid, falling_v, falling_f) - np.interp(grid, rising_v, rising_f)
    area = abs(float(np.sum(0.5 * (force[1:] + force[:-1]) * np.diff(v))))
    return float(np.max(np.abs(gap))), area


def lag_summary(loops: dict[float, dict], params: FrictionParams = STANDARD) -> dict:
    """Loop width and area per ω; whether both grow with ω."""
    omegas = sorted(loops)
    widths, areas = zip(
        *(loop_width(loops[w]["v_prescribed"], loops[w]["F"]) for w in omegas), strict=True
    )
    return {
        "omegas_rad_s": omegas,
        "max_force_gap_N": list(widths),
        "loop_area_N_m_s": list(areas),
        "widens_with_omega": bool(np.all(np.diff(widths) > 0) and np.all(np.diff(areas) > 0)),
        "max_abs_z_over_Fs_sigma0": max(_z_ratio(loops[w]["z"], params) for w in omegas),
    }


def breakaway_point(traj) -> tuple[float, float, float]:
    """(t_b [s], friction F(t_b) [N], applied force at t_b [N]) at the break-away.

    Break-away is the first maximum of the friction force: up to it the bristles hold the
    applied force (F follows it, less m·a); past it they yield and F falls towards the
    Coulomb level while the mass accelerates into gross sliding. The break-away force is
    that largest friction force F(t_b); the applied force at t_b exceeds it by m·a(t_b),
    negligible at slow rates.
    """
    f = traj["F"]
    peaks = np.flatnonzero((f[1:-1] >= f[:-2]) & (f[1:-1] > f[2:])) + 1
    if peaks.size == 0:
        nan = float("nan")
        return nan, nan, nan
    i = int(peaks[0])
    return float(traj["t"][i]), float(f[i]), float(traj["F_applied"][i])


def breakaway_summary(runs: dict[float, dict], params: FrictionParams = STANDARD) -> dict:
    """Break-away force (peak friction) and applied force at break-away against the rate."""
    rates = sorted(runs)
    points = [breakaway_point(runs[r]) for r in rates]
    forces = [p[1] for p in points]
    return {
        "rates_N_s": rates,
        "breakaway_force_N": forces,
        "applied_force_at_breakaway_N": [p[2] for p in points],
        "breakaway_time_s": [p[0] for p in points],
        "falls_with_rate": bool(np.all(np.diff(forces) < 0)),
        "Fs_N": float(params.Fs),
        "Fc_N": float(params.Fc),
        "max_abs_z_over_Fs_sigma0": max(_z_ratio(runs[r]["z"], params) for r in rates),
    }


def _z_ratio(z, params) -> float:
    return float(np.max(np.abs(z)) / (params.Fs / params.sigma0))


# --- files ----------------------------------------------------------------------------------


def _write_csv(path: Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    table = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
    # 10 significant digits: t to 1 µs over 40 s, z to 1e-15 m; keeps the files ≲ 4 MB.
    np.savetxt(path, table, delimiter=",", header=",".join(names), comments="", fmt="%.10g")


_COLUMNS = ("t", "x", "v", "F", "z")


def _breakaway_rows(t: np.ndarray, t_break: float) -> np.ndarray:
    """Sample indices to write: ≤ 1 ms apart (and ≥ 1,000) from 0.9·t_break on, where the
    mass breaks away and slides; 200 over the smooth presliding ramp before."""
    dt = t[1] - t[0]
    window = np.flatnonzero(t >= 0.9 * t_break)
    stride = int(np.clip(1e-3 // dt, 1, max(1, window.size // 1000)))
    coarse = np.arange(0, window[0], max(1, window[0] // 200))
    return np.concatenate([coarse, window[::stride]])


def run(name: str, out_dir) -> dict:
    """Run experiment `name` (one of `EXPERIMENTS`) and write `out_dir/NAME.{csv,png,json}`.

    Returns the summary (also in the JSON file). Raises `InputError` for an unknown name,
    `PathError` where `out_dir` cannot be written, before any work.
    """
    _require(name)
    out_dir = check_output_dir(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    csv, png = out_dir / f"{name}.csv", out_dir / f"{name}.png"
    if name == "stick-slip":
        traj = stick_slip()
        _write_csv(csv, {k: traj[k] for k in (*_COLUMNS, "x_spring", "F_applied")})
        summary = stick_slip_summary(traj)
        plots.stick_slip(traj, summary, png, fs=float(STANDARD.Fs), fc=float(STANDARD.Fc),
                         title=f"Stick-slip: unit mass, spring k = {STIFFNESS:g} N/m pulled at "
                         f"{PULL_VELOCITY:g} m/s; period {summary['period_s']:.3f} s "
                         "(vertical lines: slip onsets, v > vs)")  # fmt: skip
    elif name == "presliding":
        traj = presliding()
        _write_csv(csv, {k: traj[k] for k in (*_COLUMNS, "F_applied")})
        summary = presliding_summary(traj)
        sliding = "sliding" if summary["sliding"] else "no gross sliding (|v| < vs throughout)"
        plots.presliding(traj, summary, png, title="Presliding: applied force ramped to "
                         f"±{PRESLIDING_FRACTION:g}·Fs and held; {sliding}")  # fmt: skip
    elif name == "lag":
        loops = {w: lag_loop(w) for w in LAG_OMEGAS}
        stacked = {k: np.concatenate([loops[w][k] for w in LAG_OMEGAS]) for k in _COLUMNS}
        stacked["v_prescribed"] = stacked["v"]  # the same column, named as in the brief
        stacked["omega"] = np.concatenate([np.full(loops[w]["t"].shape, w) for w in LAG_OMEGAS])
        _write_csv(csv, stacked)
        summary = lag_summary(loops)
        v = np.linspace(0.4e-3, 2.6e-3, 400)
        steady = np.asarray(stribeck(v, STANDARD) + STANDARD.sigma2 * v)
        plots.frictional_lag(loops, summary, v, steady, png, title="Frictional lag: "
                             "v = 1e-3·(cos ωt + 1.5) m/s, one period each")  # fmt: skip
    else:
        runs = {r: breakaway_run(r) for r in BREAKAWAY_RATES}
        summary = breakaway_summary(runs)
        parts = []
        for r, t_b in zip(BREAKAWAY_RATES, summary["breakaway_time_s"], strict=True):
            keep = _breakaway_rows(runs[r]["t"], t_b)
            part = {k: runs[r][k][keep] for k in (*_COLUMNS, "F_applied")}
            part["rate"] = np.full(part["t"].shape, r)
            parts.append(part)
        _write_csv(csv, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
        plots.breakaway(runs, summary, png, title="Break-away: free unit mass under F = r·t; "
                        "break-away force = the peak friction force before gross sliding")
    (out_dir / f"{name}.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary
