"""Figures of the classic LuGre experiments (`experiments/classic.py`)."""

from __future__ import annotations

from pathlib import Path

from . import figure


def stick_slip(traj, summary, path: Path, *, fs: float, fc: float, title: str) -> Path:
    """Stick-slip: positions, velocity with the slip onsets, spring and friction forces."""
    fig, axes = figure.panels(3, 1, (9, 8))
    t = traj["t"]
    ax = axes[0, 0]
    ax.plot(t, traj["x_spring"], "--", lw=1, label="spring end")
    ax.plot(t, traj["x"], lw=1.2, label="mass x")
    ax.set_ylabel("position [m]")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    ax.plot(t, traj["v"], lw=1.2)
    for onset in summary["slip_onsets_s"]:
        ax.axvline(onset, color="k", lw=0.6, alpha=0.4)
    ax.set_ylabel("velocity v [m/s]")
    ax = axes[2, 0]
    ax.plot(t, traj["F_applied"], lw=1, label="spring force")
    ax.plot(t, traj["F"], lw=1.2, label="friction force F")
    ax.axhline(fs, ls=":", color="k", lw=0.8, label="Fs, Fc")
    ax.axhline(fc, ls=":", color="k", lw=0.8)
    ax.set_ylabel("force [N]")
    ax.set_xlabel("time t [s]")
    ax.legend(fontsize=8, loc="lower right")
    return figure.finish(fig, axes, title, path)


def presliding(traj, summary, path: Path, *, title: str) -> Path:
    """Presliding: the force profile and displacement, and the hysteresis loop."""
    fig, axes = figure.panels(1, 2, (12, 4.8))
    t, x_um = traj["t"], traj["x"] * 1e6
    ax = axes[0, 0]
    ax.plot(t, x_um, lw=1.2, color="C0")
    ax.set_xlabel("time t [s]")
    ax.set_ylabel("displacement x [µm]", color="C0")
    twin = ax.twinx()
    twin.plot(t, traj["F_applied"], lw=1, color="C1")
    twin.set_ylabel("applied force [N]", color="C1")
    ax.set_title("force profile and displacement")
    ax = axes[0, 1]
    ax.plot(traj["F_applied"], x_um, lw=1.2)
    ax.plot(traj["F_applied"][0], x_um[0], "ko", ms=4, label="start")
    ax.set_xlabel("applied force [N]")
    ax.set_ylabel("displacement x [µm]")
    ax.set_title(f"hysteresis: max |x| = {summary['max_abs_x_m'] * 1e6:.1f} µm, "
                 f"max |v| = {summary['max_abs_v_m_s']:.1e} m/s")  # fmt: skip
    ax.legend(fontsize=8)
    return figure.finish(fig, axes, title, path)


def frictional_lag(loops, summary, steady_v, steady_f, path: Path, *, title: str) -> Path:
    """Frictional lag: friction against velocity, one loop per ω, and the steady curve."""
    fig, axes = figure.panels(1, 1, (8, 5.5))
    ax = axes[0, 0]
    ax.plot(steady_v * 1e3, steady_f, "k--", lw=1, label="steady state g(v) + σ2·v")
    for omega, width in zip(summary["omegas_rad_s"], summary["max_force_gap_N"], strict=True):
        loop = loops[omega]
        ax.plot(loop["v_prescribed"] * 1e3, loop["F"], lw=1.3,
                label=f"ω = {omega:g} rad/s (max gap {width:.3f} N)")  # fmt: skip
    ax.set_xlabel("velocity v [mm/s]")
    ax.set_ylabel("friction force F [N]")
    ax.legend(fontsize=8)
    return figure.finish(fig, axes, title, path)


def breakaway(runs, summary, path: Path, *, title: str) -> Path:
    """Break-away: friction against the rising applied force, and the break-away force
    against the force rate."""
    fig, axes = figure.panels(1, 2, (12, 4.8))
    ax = axes[0, 0]
    rates = summary["rates_N_s"]
    for r in rates[:: max(1, len(rates) // 5)]:
        traj = runs[r]
        ax.plot(traj["F_applied"], traj["F"], lw=1.1, label=f"r = {r:.3g} N/s")
    ax.set_xlabel("applied force r·t [N]")
    ax.set_ylabel("friction force F [N]")
    ax.set_title("friction force while the applied force rises")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.semilogx(rates, summary["breakaway_force_N"], "o-", label="break-away force (peak F)")
    ax.semilogx(rates, summary["applied_force_at_breakaway_N"], "s--", ms=4,
                label="applied force at that instant")  # fmt: skip
    ax.axhline(summary["Fs_N"], ls=":", color="k", lw=0.8)
    ax.axhline(summary["Fc_N"], ls=":", color="k", lw=0.8)
    ax.annotate("Fs", (rates[0], summary["Fs_N"]), va="bottom", fontsize=8)
    ax.annotate("Fc", (rates[0], summary["Fc_N"]), va="bottom", fontsize=8)
    ax.set_xlabel("rate of the applied force r [N/s]")
    ax.set_ylabel("force [N]")
    ax.set_title("break-away force against the force rate")
    ax.legend(fontsize=8)
    return figure.finish(fig, axes, title, path)
