"""The cylinder model (paper eqs. 1-7) as a vector field, with its regularizations.

State y = (x, v, z, p2): piston travel downward [m], velocity [m/s], mean bristle
deflection [m], rod-chamber gauge pressure [Pa]. The run starts at rest, y0 = 0, which is
exactly where the equations are non-smooth. The LuGre friction (eqs. 1-3) is
`friction.LuGre`. Regularizations (constants are parameters):

- |v| → sqrt(v² + v_reg²). Used in dz/dt and in the Stribeck exponent. At the plateau the
  relative bias of the friction force is (v_reg/v)²/2 ≈ 2e-10 for the default 1e-6 m/s.
- (|v|/vs)^n (infinite slope at v = 0 for n < 1) is evaluated as exp(n·log(|v|_reg/vs)):
  finite value and finite derivatives, including with respect to n.
- √p2 in Q = C·√p2 → C·p2/(p2² + p_reg²)^(1/4) (Modelica.Fluid `regRoot`, Simscape
  orifices): linear near zero, √ beyond; plateau bias ≈ (p_reg/p2)²/4 ≈ 2.5e-9 for the
  default 10 Pa. Symmetric, so a back-flow (p2 < 0) is handled too.

The valve that starts the motion opens over `t_open`: the throttle's coefficient is
C·s(t/t_open), s the C¹ smoothstep (`valve_opening`); t_open = 0 opens it at once, with
C itself (not C·1: the same arithmetic as without a valve). The vector field depends on
t only through it; without a time (`t=None`: the plateau, its stability) it is open.

The one `jnp.where` (t_open > 0) selects between finite values, so no NaN can leak into
gradients through an untaken branch.
"""

from __future__ import annotations

import jax.numpy as jnp

from . import friction
from .params import Params

# The LuGre friction lives in `friction.py` (one implementation); these are its public
# names here, kept for the callers that know them as `cylinder.*`.
abs_reg = friction.abs_reg
stribeck = friction.stribeck
bristle_rate = friction.lugre_rate
friction_force = friction.lugre_force


def valve_opening(t, t_open):
    """The valve's opening at time t [s], 0 → 1 over t_open: s = clip(t/t_open, 0, 1),
    s²·(3 − 2s) (C¹: no jump in dQ/dt for the stiff solver's steps); 1 where t_open = 0."""
    opening = t_open > 0
    s = jnp.clip(t / jnp.where(opening, t_open, 1.0), 0.0, 1.0)
    return opening, s * s * (3.0 - 2.0 * s)


def throttle(p: Params, t=None):
    """The throttle's coefficient at time t [m³/(s·Pa^0.5)]: C, ramped while the valve
    opens (`valve_opening`); C where `t` is None (the valve long open)."""
    if t is None:
        return p.C
    opening, fraction = valve_opening(t, p.t_open)
    return jnp.where(opening, p.C * fraction, p.C)


def flow(p2, p: Params, t=None):
    """Q = C·√p2 [m³/s], eq. 7, as a regularized root, C opening with the valve."""
    # ^(1/4) as two square roots: measured cheaper than `power` (a log and an exp).
    return throttle(p, t) * p2 / jnp.sqrt(jnp.sqrt(p2 * p2 + p.p_reg * p.p_reg))


def volume(x, p: Params):
    """Rod-chamber oil volume V = V0 − A2·x [m³]: it shrinks as the piston descends."""
    return p.V0 - p.A2 * x


def stroke(p: Params):
    """Travel at which the rod chamber would be empty, V0/A2 [m]."""
    return p.V0 / p.A2


LUGRE = friction.LuGre()


def rates(y, p: Params, model: friction.FrictionModel = LUGRE, t=None):
    """dy/dt for physical y = (x, v, z, p2) at time t (the valve's, `throttle`), eqs. 1, 3,
    4, 5, 7, with a friction model.

    `y` is a tuple of four scalars (or equal-shape arrays), and so is the result: under
    `vmap` each state component stays a contiguous array, which measured 2.4× faster per
    step than a (batch, 4) array when it was chosen. Models without an internal
    state (Coulomb, Stribeck) keep z at 0.
    """
    x, v, z, p2 = y
    mass = p.m0 + p.m
    dz, force = model.rate_and_force(v, z, p)
    dv = p.g - (force + p2 * p.A2) / mass
    dp2 = p.E / volume(x, p) * (p.A2 * v - flow(p2, p, t))
    return (v, dv, dz, dp2)


def state_scale(p: Params):
    """Typical magnitudes of (x, v, z, p2), so one tolerance means the same for all four.

    x: 0.1 m (the stroke is 0.2 m); v: 0.1 m/s; z: Fs/σ0, the largest bristle deflection;
    p2: (m0 + m)·g/A2, the pressure that holds the load.
    """
    return (0.1, 0.1, p.Fs / p.sigma0, (p.m0 + p.m) * p.g / p.A2)


def scaled_rates(t, y_scaled, p: Params, model: friction.FrictionModel = LUGRE):
    """The vector field on scaled states, in diffrax's (t, y, args) form."""
    scale = state_scale(p)
    physical = tuple(yi * si for yi, si in zip(y_scaled, scale, strict=True))
    return tuple(di / si for di, si in zip(rates(physical, p, model, t), scale, strict=True))
