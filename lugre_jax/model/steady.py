"""The exact plateau: the steady sliding state, as a differentiable root find.

At steady sliding dz/dt = 0, dp2/dt = 0 and dv/dt = 0 give, for v > 0,
    (m0 + m)·g = g(v) + σ2·v + A2·(A2·v/C)²
(σ0·z = g(v), Q = A2·v, p2 = (A2·v/C)²). It is independent of E, σ0, σ1 and V0, and is
written here without the regularizations of `cylinder.py`, so it is an independent oracle.
The plateau's linear stability at x = 0 (oil volume V0) comes with it (`stability.py`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..errors import InputError
from .params import Params
from .stability import STABILITY_METRICS, plateau_stability


class SteadyState(NamedTuple):
    v: jax.Array  # plateau velocity [m/s]
    p2: jax.Array  # plateau pressure [Pa]
    friction: jax.Array  # friction force g(v) + σ2·v [N]
    z: jax.Array  # bristle deflection g(v)/σ0 [m]; NaN for a model without bristles
    converged: jax.Array  # bool
    # The plateau's linear stability at x = 0 (`stability.py`), NaN without a plateau.
    eigenvalues: jax.Array  # (3,) complex, of (v, z, p2), the least damped first
    stability_margin: jax.Array  # −max Re λ [1/s]
    judder_frequency: jax.Array  # the least-damped oscillatory mode's frequency [Hz]
    damping_ratio: jax.Array  # that mode's −Re λ/|λ| [-]
    stable: jax.Array  # bool: Routh-Hurwitz on the characteristic polynomial


def _stribeck_exact(v, p: Params):
    return p.Fc + (p.Fs - p.Fc) * jnp.exp(-((v / p.vs) ** p.n))


def sliding_friction(v, p: Params, friction: str = "lugre"):
    """Steady sliding friction force [N] of each model at v > 0, unregularized."""
    if friction in ("lugre", "stribeck"):
        return _stribeck_exact(v, p) + p.sigma2 * v
    if friction in ("coulomb", "dahl"):  # Dahl settles to σ0·z = Fc
        return p.Fc + p.sigma2 * v
    raise InputError(f"no steady state for friction model '{friction}'")


def bristle_deflection(v, p: Params, friction: str = "lugre"):
    """Steady bristle deflection z = g(v)/σ0 [m] (Dahl: Fc/σ0), NaN where the model has no
    bristle state (coulomb, stribeck: a static map of v whose z is a dummy, not a value)."""
    from .friction import get

    if get(friction).state_size == 0:
        return jnp.full_like(v, jnp.nan)
    return (sliding_friction(v, p, friction) - p.sigma2 * v) / p.sigma0


def residual(v, p: Params, friction: str = "lugre"):
    """Force balance at steady sliding [N]: zero at the plateau."""
    return (p.m0 + p.m) * p.g - sliding_friction(v, p, friction) - p.A2 * (p.A2 * v / p.C) ** 2


def steady_state(
    params: Params, *, friction: str = "lugre", rtol: float = 1e-13, atol: float = 1e-15
) -> SteadyState:
    """The plateau of `params` (scalar members; `vmap` for batches).

    Differentiable with respect to every parameter by the implicit function theorem
    (optimistix's implicit adjoint). Members whose load cannot overcome Coulomb friction
    have no sliding state: `converged` is False and the values are NaN.
    """
    import optimistix as optx  # here: a process that loads the exported solve never needs it

    p = params
    drive = (p.m0 + p.m) * p.g - p.Fc
    # Upper bound on the root: all of the drive taken by the throttle (g ≥ Fc, σ2·v ≥ 0).
    v_max = p.C / p.A2 * jnp.sqrt(jnp.maximum(drive, 0.0) / p.A2)
    # Newton on v = v_max·u, u in (0, 1]: from u = 1 the residual is convex enough to
    # converge monotonically for the Stribeck shapes used here.
    scaled = lambda u, args: residual(u * v_max, p, friction) / jnp.maximum(drive, 1e-300)  # noqa: E731
    solver = optx.Newton(rtol=rtol, atol=atol)
    sol = optx.root_find(scaled, solver, jnp.ones_like(v_max), max_steps=200, throw=False)
    v = sol.value * v_max
    converged = (sol.result == optx.RESULTS.successful) & (drive > 0) & (v > 0)
    v = jnp.where(converged, v, jnp.nan)
    p2, z = (p.A2 * v / p.C) ** 2, bristle_deflection(v, p, friction)
    # Finite stand-ins where there is no plateau (NaN below): no NaN reaches a gradient.
    safe = lambda a, rest: jnp.where(converged, a, rest)  # noqa: E731
    stability = plateau_stability(p, safe(v, p.vs), safe(z, 0.0), safe(p2, p.p_reg), 0.0,
                                  friction)  # fmt: skip
    nan = lambda a: jnp.where(converged, a, jnp.nan)  # noqa: E731
    return SteadyState(
        v=v,
        p2=p2,
        friction=sliding_friction(v, p, friction),
        z=z,
        converged=converged,
        eigenvalues=nan(stability.eigenvalues),
        stability_margin=nan(stability.stability_margin),
        judder_frequency=nan(stability.judder_frequency),
        damping_ratio=nan(stability.damping_ratio),
        stable=converged & stability.stable,
    )


def steady_velocity(params: Params, friction: str = "lugre") -> jax.Array:
    return steady_state(params, friction=friction).v


def elasticities(params: Params, names, friction: str = "lugre") -> dict[str, jax.Array]:
    """Exact elasticities (θ/v)·∂v/∂θ of the plateau velocity to each named parameter."""
    grads = jax.grad(lambda q: steady_velocity(q, friction))(params)
    v = steady_velocity(params, friction)
    return {name: getattr(grads, name) * getattr(params, name) / v for name in names}


def stability_metrics(params: Params, friction: str = "lugre") -> dict[str, jax.Array]:
    """{`STABILITY_METRICS`: values} of the plateau of `params` at x = 0, the metrics a
    sweep's members get from their parameters; `params`' leaves all scalars or all of
    one shape (N,) (`vmap`-ed here)."""
    one = lambda q: {k: getattr(steady_state(q, friction=friction), k)  # noqa: E731
                     for k in STABILITY_METRICS}  # fmt: skip
    out = jax.vmap(one)(params) if jnp.ndim(params.m) > 0 else one(params)
    # In `STABILITY_METRICS`' order (a pytree's dict comes back sorted): the slot loop
    # stacks a member's metrics in the order they come.
    return {k: out[k] for k in STABILITY_METRICS}


# The stability's outputs that have elasticities (`stable` is a flag).
STABILITY_OUTPUTS = (*STABILITY_METRICS, "damping_ratio")


def stability_elasticities(params: Params, names, friction: str = "lugre") -> dict:
    """{output: {name: (θ/y)·∂y/∂θ}} for each of `STABILITY_OUTPUTS`, by autodiff through
    the plateau (implicit function theorem) and its eigenvalues (`stability.py`)."""

    def outputs(q):
        state = steady_state(q, friction=friction)
        return {k: getattr(state, k) for k in STABILITY_OUTPUTS}

    values, jac = outputs(params), jax.jacrev(outputs)(params)
    return {k: {n: getattr(jac[k], n) * getattr(params, n) / values[k] for n in names}
            for k in STABILITY_OUTPUTS}  # fmt: skip


def summary(params: Params, names, friction: str = "lugre") -> dict[str, jax.Array]:
    """The plateau, its pressure, friction force and bristle deflection (NaN without
    bristles), whether there is one, the elasticities of the plateau velocity to `names`,
    and the plateau's stability with its elasticities: what `lugre-jax steady` prints, as
    one function (compiled once per machine: `steady_summary`)."""
    state = steady_state(params, friction=friction)
    stability = {k: getattr(state, k) for k in STABILITY_OUTPUTS}
    return {"v_plateau": state.v, "p2_plateau": state.p2, "F_plateau": state.friction,
            "z_plateau": state.z, "converged": state.converged,
            "elasticities": elasticities(params, names, friction),
            "eigenvalues_real": state.eigenvalues.real,
            "eigenvalues_imag": state.eigenvalues.imag, **stability, "stable": state.stable,
            "stability_elasticities": stability_elasticities(params, names, friction)}  # fmt: skip


def steady_summary(values: dict[str, float], names: tuple[str, ...],
                   friction: str = "lugre") -> dict:  # fmt: skip
    """`summary` of the member `values` (every name of `ALL_NAMES`) as Python values,
    through a traced function exported for the next process (`lugre_jax.compiled`).
    `z_plateau` is NaN for a friction model without bristle state."""
    import numpy as np

    from ..compiled import exported
    from .params import ALL_NAMES, columns_example

    fn = exported("steady", lambda: lambda columns: summary(Params(**columns), names, friction),
                  (columns_example(()),), (names, friction))  # fmt: skip
    out = jax.device_get(fn({k: np.asarray(values[k], dtype=np.float64) for k in ALL_NAMES}))
    nested = ("converged", "stable", "elasticities", "stability_elasticities",
              "eigenvalues_real", "eigenvalues_imag")  # fmt: skip
    result = {k: float(v) for k, v in out.items() if k not in nested}
    result["converged"], result["stable"] = bool(out["converged"]), bool(out["stable"])
    result["elasticities"] = {n: float(e) for n, e in out["elasticities"].items()}
    result["eigenvalues"] = [[float(re), float(im)] for re, im in
                             zip(out["eigenvalues_real"], out["eigenvalues_imag"], strict=True)]
    result["stability_elasticities"] = {
        k: {n: float(e) for n, e in v.items()} for k, v in out["stability_elasticities"].items()}
    return result
