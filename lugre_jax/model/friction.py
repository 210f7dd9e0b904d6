"""Friction models: Coulomb, Stribeck, Dahl and LuGre, smooth at v = 0.

Every model maps a sliding velocity v [m/s] and an internal state z [m] to a friction force
F [N] that opposes the motion, and gives dz/dt [m/s] (identically 0 for the stateless models,
which have `state_size = 0` and ignore z). The parameters `p` may be any object with the
attributes sigma0 sigma1 sigma2 Fs Fc vs n v_reg (`lugre_jax.Params`, `FrictionParams`);
scalars or equal-shape arrays.

The regularizations are those of `cylinder.py`, so Newton iterations and `jax.jacfwd` stay
finite at v = 0 (no `jnp.where`, so no NaN from an untaken branch reaches a gradient):

- |v| → |v|_reg = sqrt(v² + v_reg²);
- (|v|/vs)^n → exp(n·log(|v|_reg/vs)) (finite for n < 1 too, and differentiable in n);
- sign(v) → v/|v|_reg in the stateless models: a steep linear law of slope F/v_reg for
  |v| ≲ v_reg, within (v_reg/v)²/2 of the sign function beyond.
"""

from __future__ import annotations

import abc
from typing import Any, ClassVar, Protocol

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .names import FRICTION_MODELS, ParameterError, check_choice


class HasFrictionParams(Protocol):
    """What the models read from `p` (`lugre_jax.Params` qualifies)."""

    sigma0: Any  # bristle stiffness [N/m]
    sigma1: Any  # bristle damping [N·s/m]
    sigma2: Any  # viscous coefficient [N·s/m]
    Fs: Any  # static (stiction) force [N]
    Fc: Any  # Coulomb force [N]
    vs: Any  # Stribeck velocity [m/s]
    n: Any  # Stribeck exponent [-]
    v_reg: Any  # velocity regularization [m/s]


class FrictionParams(eqx.Module):
    """Friction parameters alone (SI units), for experiments without the cylinder.

    Defaults are the standard set of Canudas de Wit, Olsson, Åström and Lischinsky (IEEE TAC
    1995); `v_reg` is ours (see `lugre_jax.experiments.classic`). Checked at construction.
    """

    sigma0: Any = 1e5
    sigma1: Any = float(np.sqrt(1e5))
    sigma2: Any = 0.4
    Fs: Any = 1.5
    Fc: Any = 1.0
    vs: Any = 1e-3
    n: Any = 2.0
    v_reg: Any = 1e-10

    def __check_init__(self):
        values = [getattr(self, name) for name in _FIELDS]
        if any(isinstance(x, jax.core.Tracer) for x in values):
            return  # inside jit/vmap: checked where the concrete values were built
        a = {name: np.asarray(x, dtype=float) for name, x in zip(_FIELDS, values, strict=True)}
        for name, value in a.items():
            if not np.all(np.isfinite(value)):
                raise ParameterError(f"{name} must be finite, got {value}")
        for name in ("sigma0", "Fc", "vs", "n", "v_reg"):
            if not np.all(a[name] > 0):
                raise ParameterError(f"{name} must be positive, got {a[name]}")
        for name in ("sigma1", "sigma2"):
            if not np.all(a[name] >= 0):
                raise ParameterError(f"{name} must be non-negative, got {a[name]}")
        if not np.all(a["Fc"] <= a["Fs"]):
            raise ParameterError(f"Fc must not exceed Fs, got Fc = {a['Fc']}, Fs = {a['Fs']}")


_FIELDS = ("sigma0", "sigma1", "sigma2", "Fs", "Fc", "vs", "n", "v_reg")


# --- the shared building blocks (also `cylinder.py`'s public names) -----------------------


def abs_reg(v, v_reg):
    """Smooth |v|: sqrt(v² + v_reg²)."""
    return jnp.sqrt(v * v + v_reg * v_reg)


def stribeck(v, p: HasFrictionParams):
    """g(v) = Fc + (Fs − Fc)·exp(−(|v|/vs)^n) [N], regularized at v = 0."""
    ratio_pow_n = jnp.exp(p.n * jnp.log(abs_reg(v, p.v_reg) / p.vs))
    return p.Fc + (p.Fs - p.Fc) * jnp.exp(-ratio_pow_n)


def lugre_rate(v, z, p: HasFrictionParams):
    """dz/dt = v − σ0·|v|·z/g(v) [m/s] (LuGre bristle dynamics, with |v| as is standard)."""
    return v - p.sigma0 * abs_reg(v, p.v_reg) * z / stribeck(v, p)


def lugre_force_from_rate(v, z, dz, p: HasFrictionParams):
    """F = σ0·z + σ1·dz/dt + σ2·v [N], given dz/dt (so a vector field computes it once)."""
    return p.sigma0 * z + p.sigma1 * dz + p.sigma2 * v


def lugre_force(v, z, p: HasFrictionParams):
    """F = σ0·z + σ1·dz/dt + σ2·v [N] (LuGre friction force)."""
    return lugre_force_from_rate(v, z, lugre_rate(v, z, p), p)


def smooth_sign(v, v_reg):
    """sign(v) → v/|v|_reg: odd, smooth, ±1 within (v_reg/v)²/2 for |v| ≫ v_reg."""
    return v / abs_reg(v, v_reg)


# --- the models ---------------------------------------------------------------------------


class FrictionModel(eqx.Module):
    """A friction law: `force(v, z, p)` [N] and internal-state rate `rate(v, z, p)` [m/s].

    `state_size` is 1 when z is a real state (Dahl, LuGre) and 0 when the model is a static
    map of v (then `rate` is 0 and z is ignored, so a caller may carry a dummy z = 0).
    """

    name: ClassVar[str]
    state_size: ClassVar[int]

    @abc.abstractmethod
    def rate(self, v, z, p: HasFrictionParams):
        """dz/dt [m/s]."""

    @abc.abstractmethod
    def force(self, v, z, p: HasFrictionParams):
        """Friction force F [N], positive when it opposes a positive v."""

    def rate_and_force(self, v, z, p: HasFrictionParams):
        """(dz/dt, F) together; models whose F uses dz/dt compute it once."""
        return self.rate(v, z, p), self.force(v, z, p)


class Coulomb(FrictionModel):
    """Coulomb plus viscous friction, F = Fc·v/|v|_reg + σ2·v, smoothed at v = 0.

    The sign function is replaced by v/sqrt(v² + v_reg²): for |v| ≲ v_reg the law is a steep
    viscous one of slope Fc/v_reg, so a body held by a force F < Fc creeps at about
    F·v_reg/Fc instead of sticking exactly; no stiction (Fs is not used).
    """

    name: ClassVar[str] = "coulomb"
    state_size: ClassVar[int] = 0

    def rate(self, v, z, p: HasFrictionParams):
        return 0.0 * v

    def force(self, v, z, p: HasFrictionParams):
        return p.Fc * smooth_sign(v, p.v_reg) + p.sigma2 * v


class Stribeck(FrictionModel):
    """Steady-state Stribeck friction, F = g(v)·v/|v|_reg + σ2·v, smoothed as `Coulomb`.

    This is the force LuGre settles to at constant v (dz/dt = 0 gives σ0·z = g(v)·v/|v|_reg).
    """

    name: ClassVar[str] = "stribeck"
    state_size: ClassVar[int] = 0

    def rate(self, v, z, p: HasFrictionParams):
        return 0.0 * v

    def force(self, v, z, p: HasFrictionParams):
        return stribeck(v, p) * smooth_sign(v, p.v_reg) + p.sigma2 * v


class Dahl(FrictionModel):
    """Dahl's model, exponent α = 1, in the state form of Canudas de Wit et al. (1995).

    dz/dt = v − σ0·|v|·z/Fc, F = σ0·z + σ2·v: Dahl's dF/dx = σ0·(1 − F/Fc·sign v) written with
    the bristle deflection z = F/σ0, plus a viscous term. It is LuGre with g ≡ Fc and σ1 = 0:
    presliding hysteresis, no stiction and no Stribeck effect.
    """

    name: ClassVar[str] = "dahl"
    state_size: ClassVar[int] = 1

    def rate(self, v, z, p: HasFrictionParams):
        return v - p.sigma0 * abs_reg(v, p.v_reg) * z / p.Fc

    def force(self, v, z, p: HasFrictionParams):
        return p.sigma0 * z + p.sigma2 * v


class LuGre(FrictionModel):
    """LuGre (Canudas de Wit et al. 1995): dz/dt = v − σ0|v|z/g(v), F = σ0z + σ1ż + σ2v.

    g(v) = Fc + (Fs − Fc)·exp(−(|v|/vs)^n). The same functions `cylinder.py` uses.
    """

    name: ClassVar[str] = "lugre"
    state_size: ClassVar[int] = 1

    def rate(self, v, z, p: HasFrictionParams):
        return lugre_rate(v, z, p)

    def force(self, v, z, p: HasFrictionParams):
        return lugre_force(v, z, p)

    def rate_and_force(self, v, z, p: HasFrictionParams):
        dz = lugre_rate(v, z, p)
        return dz, lugre_force_from_rate(v, z, dz, p)


MODELS: dict[str, FrictionModel] = {
    "coulomb": Coulomb(),
    "stribeck": Stribeck(),
    "dahl": Dahl(),
    "lugre": LuGre(),
}


def get(name: str) -> FrictionModel:
    """The model registered as `name`.

    Raises `InputError` for an unknown name, suggesting the closest known one.
    """
    return MODELS[check_choice(name, FRICTION_MODELS, "friction model")]


def passivity_warning(p: HasFrictionParams) -> str | None:
    """A sentence when σ1 > σ2·Fc/(Fs − Fc), else None.

    Åström and Canudas de Wit (IEEE CSM 2008) show the LuGre map v → F is dissipative when
    σ1 ≤ σ2·Fc/(Fs − Fc) (the bound is infinite when Fs = Fc). Parameters are read as
    concrete scalars; for a batch the warning names the first violating member.
    """
    sigma1, sigma2, fs, fc = (np.asarray(getattr(p, k), dtype=float) for k in _PASSIVITY)
    gap = fs - fc
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(gap > 0, sigma2 * fc / np.where(gap > 0, gap, 1.0), np.inf)
    violated = np.broadcast_to(sigma1 > bound, np.broadcast_shapes(sigma1.shape, bound.shape))
    if not violated.any():
        return None
    s1 = float(np.broadcast_to(sigma1, violated.shape)[violated].ravel()[0])
    b = float(np.broadcast_to(bound, violated.shape)[violated].ravel()[0])
    where = f" (member {int(np.flatnonzero(violated)[0])})" if violated.ndim else ""
    return (
        f"LuGre parameters are not passive{where}: sigma1 = {s1:g} N*s/m exceeds "
        f"sigma2*Fc/(Fs - Fc) = {b:g} N*s/m (Åström & Canudas de Wit 2008): the map from velocity "
        "to friction force is not guaranteed to be dissipative"
    )


_PASSIVITY = ("sigma1", "sigma2", "Fs", "Fc")
