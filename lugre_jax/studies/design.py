"""Gradient-based design studies through the solver: calibration and target design.

- `calibrate`: least squares (optimistix Levenberg-Marquardt, Jacobians by forward-mode
  autodiff through the diffrax solve) of model gate times against measured ones, from
  several starting points solved as one vmapped batch.
- `target`: the parameter named by `adjust` (e.g. the throttle C) is solved exactly from
  the steady state so the plateau equals the target; the remaining `fit` parameters
  minimise the velocity overshoot v_peak/v_plateau − 1 (BFGS, reverse-mode gradients).

Bounds are enforced by construction: a fitted θ = exp(log lo + (log hi − log lo)·σ(u)),
σ the logistic function, so every iterate is a physical member.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..config_io import (
    ConfigError,
    check_keys,
    choice,
    number,
    parse_shared,
    read_toml,
    tables_sha256,
)
from ..model.params import ALL_NAMES, Params, suggest
from ..model.steady import steady_velocity
from ..paths import check_output_dir
from ..solver.member import run_member
from ..solver.settings import SolverSettings
from . import verdicts

KINDS = ("calibrate", "target", "robust", "bayes")
# Kinds with a module of their own: `load(path, raw) -> config` (whose `kind` names it) and
# `run(config, out_dir) -> result` (with "kind", "fitted", "status", "iterations").
_KIND_MODULES = {"robust": "robust", "bayes": "bayes"}
UNREACHED_GATE_RESIDUAL = 100.0  # s
_DESIGN_KEYS = ("kind", "fit", "starts", "seed", "max_steps", "adjust", "target_v_plateau")


@dataclasses.dataclass(frozen=True)
class DesignConfig:
    path: str
    kind: str
    fit: tuple[str, ...]
    bounds: dict[str, tuple[float, float]]
    base: dict[str, float]
    simulation: SolverSettings
    starts: int = 4
    seed: int = 0
    max_steps: int = 50
    measured: tuple[tuple[float, ...], ...] = ()  # calibrate: times per gate pair
    adjust: str | None = None  # target: the parameter solved from the steady state
    target_v_plateau: float | None = None


def load_design(path: str | Path, overrides: dict[str, Any] | None = None) -> DesignConfig:
    """Read and validate a design config (TOML); `ConfigError` names the file and key.

    `overrides` maps dotted keys (`"design.draws"`) to values that replace the file's or
    add to them, checked as the file's are (`config_io.apply_overrides`; the CLI's
    `--set KEY=VALUE`)."""
    path = Path(path)
    return parse_design(read_toml(path, overrides), path)


def parse_design(raw: dict[str, Any], path: str | Path = "<config>") -> DesignConfig:
    """A design config from its tables as read (`raw`; `path` names it in errors)."""
    path = Path(path)
    design = raw.get("design", {})
    if not isinstance(design, dict):
        raise ConfigError(path, "design", "must be a table")
    kind = choice(path, "design.kind", design.get("kind"), KINDS)
    if kind in _KIND_MODULES:
        return _kind_module(kind).load(path, raw)
    check_keys(path, "", raw, ("design", "bounds", "base", "simulation", "data"))
    check_keys(path, "design.", design, _DESIGN_KEYS)
    base, simulation = parse_shared(path, raw)
    start = Params.from_mapping(base)

    fit = design.get("fit", [])
    if not isinstance(fit, list) or not all(isinstance(name, str) for name in fit):
        raise ConfigError(path, "design.fit", f"must be a list of parameter names, got {fit!r}")
    fit = tuple(fit)
    for name in fit:
        if name not in ALL_NAMES:
            raise ConfigError(path, "design.fit", f"unknown parameter '{name}'{suggest(name)}")
    adjust = design.get("adjust")
    if adjust is not None and adjust not in ALL_NAMES:
        raise ConfigError(path, "design.adjust", f"unknown parameter '{adjust}'{suggest(adjust)}")
    bounds = {}
    for name in fit + ((adjust,) if adjust else ()):
        table = raw.get("bounds", {}).get(name)
        if table is None:
            raise ConfigError(
                path, f"bounds.{name}", "missing: every fitted parameter needs bounds"
            )
        low = number(path, f"bounds.{name}.low", table.get("low"))
        high = number(path, f"bounds.{name}.high", table.get("high"))
        if not 0 < low < high:
            raise ConfigError(path, f"bounds.{name}", f"need 0 < low < high, got {low}, {high}")
        value = float(getattr(start, name))
        if not low <= value <= high:
            raise ConfigError(
                path,
                f"bounds.{name}",
                f"the start {name} = {value:g} lies outside [{low:g}, {high:g}]",
            )
        bounds[name] = (low, high)
    for name in raw.get("bounds", {}):
        if name not in bounds:
            raise ConfigError(path, f"bounds.{name}", "bounds given for a parameter not fitted")

    common = dict(
        path=str(path), kind=kind, fit=fit, bounds=bounds, base=base, simulation=simulation,
        starts=number(path, "design.starts", design.get("starts", 4), integer=True),
        seed=number(path, "design.seed", design.get("seed", 0), integer=True),
        max_steps=number(path, "design.max_steps", design.get("max_steps", 50), integer=True),
    )
    if common["starts"] < 1:
        raise ConfigError(path, "design.starts", "must be at least 1")
    if kind == "calibrate":
        if not fit:
            raise ConfigError(path, "design.fit", "calibrate needs at least one parameter")
        data = raw.get("data", {})
        check_keys(path, "data.", data, ("times",))
        times = data.get("times")
        gates = common["simulation"].gates
        if not isinstance(times, list) or not any(isinstance(t, list) and t for t in times):
            raise ConfigError(path, "data.times", "no measurements: give one list per gate pair")
        if len(times) != len(gates):
            raise ConfigError(
                path, "data.times", f"{len(times)} lists of times for {len(gates)} gate pairs"
            )
        measured = tuple(tuple(number(path, "data.times", v) for v in t) for t in times)
        return DesignConfig(**common, measured=measured)
    if adjust is None or "target_v_plateau" not in design:
        raise ConfigError(path, "design", "target needs adjust = NAME and target_v_plateau")
    if adjust in fit:
        raise ConfigError(path, "design.fit", f"'{adjust}' is the adjusted parameter")
    target = number(path, "design.target_v_plateau", design["target_v_plateau"])
    if not target > 0:
        raise ConfigError(path, "design.target_v_plateau", "must be positive")
    return DesignConfig(**common, adjust=adjust, target_v_plateau=target)


def _to_params(u, names, bounds):
    out = {}
    for i, name in enumerate(names):
        low, high = bounds[name]
        out[name] = jnp.exp(math.log(low) + (math.log(high) - math.log(low)) * jax.nn.sigmoid(u[i]))
    return out


def _to_u(values, names, bounds):
    u = []
    for name in names:
        low, high = bounds[name]
        s = (math.log(values[name]) - math.log(low)) / (math.log(high) - math.log(low))
        s = min(max(s, 1e-6), 1 - 1e-6)
        u.append(math.log(s / (1 - s)))
    return np.asarray(u)


def _starts(config: DesignConfig, names) -> np.ndarray:
    """The base values first, then scrambled Sobol points inside the bounds."""
    from scipy.stats import qmc

    base = Params.from_mapping(config.base)
    first = _to_u({n: float(getattr(base, n)) for n in names}, names, config.bounds)
    if config.starts == 1 or not names:
        return first[None, :]
    with warnings.catch_warnings():  # any number of starts is fine here
        warnings.simplefilter("ignore", UserWarning)
        s = qmc.Sobol(d=len(names), seed=config.seed).random(config.starts - 1)
    others = np.log(np.clip(s, 1e-6, 1 - 1e-6) / (1 - np.clip(s, 1e-6, 1 - 1e-6)))
    return np.vstack([first, others])


def calibrate(config: DesignConfig) -> dict[str, Any]:
    base = Params.from_mapping(config.base)
    settings = dataclasses.replace(config.simulation, adjoint="forward")
    names = config.fit
    pair = np.concatenate([np.full(len(t), i) for i, t in enumerate(config.measured)])
    measured = jnp.asarray(np.concatenate(config.measured))

    def residuals_at(values):
        out = run_member(base.replace(**values), settings)
        model = jnp.stack([out[f"t_gate{i}"] for i in range(len(config.measured))])
        # A gate not reached within t1 (NaN) costs a large finite residual, so the optimiser
        # steps back instead of failing; `where` selects tangents too, so no NaN leaks.
        r = model[pair] - measured
        return jnp.where(jnp.isfinite(r), r, UNREACHED_GATE_RESIDUAL)

    def residuals(u, args):
        return residuals_at(_to_params(u, names, config.bounds))

    solver = optx.LevenbergMarquardt(rtol=1e-8, atol=1e-10)

    @jax.jit
    def fit_all(u0):
        def one(u):
            sol = optx.least_squares(residuals, solver, u, max_steps=config.max_steps, throw=False)
            r = residuals(sol.value, None)
            return sol.value, r, sol.result == optx.RESULTS.successful, sol.stats["num_steps"]

        return jax.vmap(one)(u0)

    u, res, ok, steps = jax.device_get(fit_all(jnp.asarray(_starts(config, names))))
    cost = np.nansum(res**2, axis=1)
    cost = np.where(np.isfinite(res).all(axis=1), cost, np.inf)
    starts = []
    for k in range(len(u)):
        values = {
            n: float(v) for n, v in _to_params(jnp.asarray(u[k]), names, config.bounds).items()
        }
        starts.append(
            {
                "fitted": values,
                "sum_sq_residuals": float(cost[k]),
                "converged": bool(ok[k]),
                "iterations": int(steps[k]),
            }
        )
    best = int(np.argmin(cost))
    rms = math.sqrt(cost[best] / len(measured)) if np.isfinite(cost[best]) else float("nan")
    flags = _bound_flags(config, starts[best]["fitted"], jax.jacfwd,
                         lambda values: jnp.sum(residuals_at(values) ** 2),
                         "the sum of squared residuals")  # fmt: skip
    return {
        "kind": "calibrate",
        "fitted": starts[best]["fitted"],
        "at_bounds": flags,
        "note": verdicts.bounds_note(flags),
        "residuals": [float(r) for r in res[best]],
        "rms_residual": rms,
        "iterations": starts[best]["iterations"],
        "status": "ok" if ok[best] and np.isfinite(cost[best]) else "not_converged",
        "starts": starts,
        "gates": [list(g) for g in config.simulation.gates],
        "measured": [list(t) for t in config.measured],
    }


def target_design(config: DesignConfig) -> dict[str, Any]:
    base = Params.from_mapping(config.base)
    settings = dataclasses.replace(config.simulation, adjoint="recursive")
    names, adjust, target = config.fit, config.adjust, config.target_v_plateau
    low, high = config.bounds[adjust]

    def member_for(u):
        return member_at(_to_params(u, names, config.bounds))

    def member_at(values):
        member = base.replace(**values) if values else base
        # The adjusted parameter meets the target plateau exactly (steady state, IFT).
        log_a = jnp.log(jnp.asarray(getattr(base, adjust), dtype=float))

        def gap(x, args):
            return jnp.log(steady_velocity(member.replace(**{adjust: jnp.exp(x)}))) - jnp.log(
                target
            )

        root = optx.root_find(
            gap, optx.Newton(rtol=1e-12, atol=1e-12), log_a, max_steps=50, throw=False
        )
        return member.replace(**{adjust: jnp.exp(root.value)}), root.result

    def overshoot_at(values):
        member, _ = member_at(values)
        out = run_member(member, settings)
        return out["v_peak"] / out["v_plateau"] - 1.0

    def overshoot(u, args):
        return overshoot_at(_to_params(u, names, config.bounds))

    # Starts run one after another through one compiled function: reverse-mode gradients
    # of a vmapped diffrax solve evaluate both branches of its event root find, and the
    # untaken branch's NaN then trips lineax's input check.
    @jax.jit
    def solve_one(u0):
        def one(u):
            if names:
                sol = optx.minimise(
                    overshoot,
                    optx.BFGS(rtol=1e-6, atol=1e-8),
                    u,
                    max_steps=config.max_steps,
                    throw=False,
                )
                u_best, result, steps = sol.value, sol.result, sol.stats["num_steps"]
            else:
                u_best, result, steps = u, optx.RESULTS.successful, jnp.array(0)
            member, root_result = member_for(u_best)
            out = run_member(member, settings)
            ok = (result == optx.RESULTS.successful) & (root_result == optx.RESULTS.successful)
            return u_best, getattr(member, adjust), out["v_plateau"], out["v_peak"], ok, steps

        return one(u0)

    runs = [jax.device_get(solve_one(jnp.asarray(u0))) for u0 in _starts(config, names)]
    u, adjusted, v_plateau, v_peak, ok, steps = (np.stack(x) for x in zip(*runs, strict=True))
    over = v_peak / v_plateau - 1
    # The adjusted parameter must meet the target inside its own bounds: the root find is
    # unbounded (in log space), so a target that needs it beyond them is out of reach.
    inside = (np.abs(v_plateau / target - 1) < 1e-4) & (adjusted >= low) & (adjusted <= high)
    over_ranked = np.where(inside & np.isfinite(over), over, np.inf)
    best = int(np.argmin(over_ranked))
    fitted = {
        n: float(v) for n, v in _to_params(jnp.asarray(u[best]), names, config.bounds).items()
    }
    fitted[adjust] = float(adjusted[best])
    status = _status(bool(ok[best]), bool(inside[best]), fitted, config.bounds, names)
    # Reverse mode, as the search's own gradients (the settings' recursive adjoint).
    flags = _bound_flags(config, {n: fitted[n] for n in names}, jax.grad, overshoot_at,
                         "the overshoot")  # fmt: skip
    return {
        "kind": "target",
        "fitted": fitted,
        "at_bounds": flags,
        "note": verdicts.bounds_note(flags),
        "target_v_plateau": target,
        "v_plateau": float(v_plateau[best]),
        "v_peak": float(v_peak[best]),
        "overshoot": float(over[best]),
        "residuals": [float(v_plateau[best] - target)],
        "iterations": int(steps[best]),
        "status": status,
        "starts": [
            {"overshoot": float(o), adjust: float(a), "converged": bool(k)}
            for o, a, k in zip(over, adjusted, ok, strict=True)
        ],
    }


def _bound_flags(config: DesignConfig, fitted: dict[str, float], transform, objective,
                 text: str) -> list[dict]:  # fmt: skip
    """`verdicts.at_bounds` of the fitted variables, with d objective / d variable at the
    result (`transform`: `jax.grad` or `jax.jacfwd`, as the settings' adjoint allows),
    computed only where one ends near a bound: it costs a compile of its own."""
    names = [n for n in config.fit if n in fitted]
    if not verdicts.near_bounds({n: fitted[n] for n in names}, config.bounds):
        return []
    theta = jnp.asarray([fitted[n] for n in names])
    slope = jax.jit(transform(lambda x: objective(dict(zip(names, x, strict=True)))))(theta)
    gradient = dict(zip(names, map(float, jax.device_get(slope)), strict=True))
    return verdicts.at_bounds({n: fitted[n] for n in names}, config.bounds, gradient, text)


def _status(converged: bool, reached: bool, fitted, bounds, names) -> str:
    if not reached:
        return "target_out_of_bounds"
    if converged:
        return "ok"
    # The logistic map sends a bound to u = ±inf, so an optimum on a bound is approached
    # but never "converged": report it as such.
    on_bound = any(
        min(abs(fitted[n] / bounds[n][0] - 1), abs(fitted[n] / bounds[n][1] - 1)) < 1e-6
        for n in names
    )
    return "ok_at_bound" if on_bound else "not_converged"


def _kind_module(kind: str):
    import importlib

    return importlib.import_module(f"{__package__}.{_KIND_MODULES[kind]}")


def run_design(config, out_dir: str | Path, *, overrides: dict[str, Any] | None = None,
               raw: dict[str, Any] | None = None) -> dict[str, Any]:  # fmt: skip
    """Run a design study; write DIR/design.json and plots; return the summary
    (`PathError` first where `out_dir` cannot be written).

    design.json records the config's tables as run (`config`: the file's, with the
    `overrides` it was loaded with; or `raw`, the tables `parse_design` was given) and
    their sha256 (`config_sha256`)."""
    check_output_dir(out_dir)
    out = Path(out_dir)
    if raw is None:
        raw = read_toml(Path(config.path), overrides)  # as it is when the study starts
    if config.kind in _KIND_MODULES:
        result = _kind_module(config.kind).run(config, out_dir)
    else:
        result = calibrate(config) if config.kind == "calibrate" else target_design(config)
        result["config_path"] = config.path
        out.mkdir(parents=True, exist_ok=True)
        (out / "design.json").write_text(json.dumps(result, indent=2) + "\n")
        _plots(config, result, out)
    # Added to what each kind wrote, so that every kind records its input the same way.
    record = {"config": raw, "config_sha256": tables_sha256(raw),
              "overrides": dict(overrides or {})}  # fmt: skip
    written = json.loads((out / "design.json").read_text())
    (out / "design.json").write_text(json.dumps({**written, **record}, indent=2,
                                                default=str) + "\n")  # fmt: skip
    result.update(record)
    return result


def _plots(config: DesignConfig, result: dict[str, Any], out: Path) -> None:
    from .. import plots
    from ..solver.member import simulate

    base = Params.from_mapping(config.base)
    fitted = base.replace(**result["fitted"])
    fields = {
        f.name: getattr(config.simulation, f.name)
        for f in dataclasses.fields(SolverSettings)
        if f.name != "t1"
    }
    before = simulate(base, t1=config.simulation.t1, **fields)
    after = simulate(fitted, t1=config.simulation.t1, **fields)
    series = {
        "start": (before.trajectory["t"], before.trajectory["v"]),
        "design": (after.trajectory["t"], after.trajectory["v"]),
    }
    hlines = {}
    if config.kind == "target":
        hlines = {f"target {config.target_v_plateau:g} m/s": config.target_v_plateau}
    plots.curves(
        series,
        out / "velocity.png",
        ylabel="velocity v [m/s]",
        title=f"design ({config.kind}): velocity",
        hlines=hlines,
    )
    if config.kind == "calibrate":
        plots.gate_comparison(
            config.measured,
            [after.metrics[f"t_gate{i}"] for i in range(len(config.measured))],
            config.simulation.gates,
            out / "gate_times.png",
        )
