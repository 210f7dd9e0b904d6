"""The plateau's linear stability: eigenvalues of the vector field's Jacobian there.

At the exact plateau (`steady.py`) the Jacobian J of (v, z, p2) ↦ (dv/dt, dz/dt, dp2/dt)
of `cylinder.rates` is taken by `jax.jacfwd`, at a travel x (x = 0: oil volume V0). x
itself is not a state here: the piston's travel only sets the oil volume, a slow drift.
Its characteristic polynomial s³ + a2·s² + a1·s + a0 gives:

- `stable` by Routh-Hurwitz, a2 > 0, a0 > 0 and a2·a1 > a0, smooth in the parameters and
  defined where eigenvalues coincide (where they are not differentiable);
- the eigenvalues, its roots by Cardano's closed form (pure JAX: an exported solve
  needs no LAPACK), polished by Newton steps on the polynomial, of which only the last is
  differentiated: from a root it carries the derivative of a simple root, −(∂p/∂θ)/p'(λ)
  (the implicit function theorem, as `steady.py` does for the plateau);
- `stability_margin` = −max Re λ [1/s], `judder_frequency` = |Im λ|/2π [Hz] of the
  oscillatory pair with the largest real part, and its `damping_ratio` −Re λ/|λ|. Without
  an oscillatory pair the frequency is 0 and the damping ratio NaN.

A friction model without bristle state (coulomb, stribeck) has no z to linearize: NaN.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import cylinder, friction
from .params import Params

# Eigenvalues with |Im λ| below this fraction of |λ| are real ones (rounding leaves ~1e-16).
_REAL = 1e-12


class Stability(NamedTuple):
    eigenvalues: jax.Array  # (3,) complex: of (v, z, p2), the least damped first
    stability_margin: jax.Array  # −max Re λ [1/s]: > 0 stable
    judder_frequency: jax.Array  # the least-damped oscillatory mode's |Im λ|/2π [Hz]
    damping_ratio: jax.Array  # its −Re λ/|λ| [-]
    stable: jax.Array  # bool, Routh-Hurwitz
    hurwitz: jax.Array  # a2·a1 − a0 [1/s³]: its sign is the criterion's last condition


def jacobian(v, z, p2, p: Params, x=0.0, friction_model: str = "lugre") -> jax.Array:
    """d(dv/dt, dz/dt, dp2/dt)/d(v, z, p2) (3 × 3) of `cylinder.rates` at (x, v, z, p2)."""
    model = friction.get(friction_model)

    def field(state):
        return jnp.stack(cylinder.rates((x, *state), p, model)[1:])

    return jax.jacfwd(field)(jnp.stack([v, z, p2]))


def characteristic(J: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(a2, a1, a0) of det(s·I − J) = s³ + a2·s² + a1·s + a0."""
    minors = (J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0] + J[0, 0] * J[2, 2] - J[0, 2] * J[2, 0]
              + J[1, 1] * J[2, 2] - J[1, 2] * J[2, 1])  # fmt: skip
    return -jnp.trace(J), minors, -jnp.linalg.det(J)


def routh_hurwitz(a2, a1, a0) -> jax.Array:
    """Whether every root of s³ + a2·s² + a1·s + a0 has a negative real part."""
    return (a2 > 0) & (a0 > 0) & (a2 * a1 > a0)


def cubic_roots(a2, a1, a0) -> jax.Array:
    """The three roots of s³ + a2·s² + a1·s + a0 (complex), by Cardano's formula."""
    a2, a1, a0 = (jnp.asarray(a, dtype=complex) for a in (a2, a1, a0))
    shift = a2 / 3
    p = a1 - a2 * shift  # t³ + p·t + q = 0 for s = t − a2/3
    q = (2 * shift * shift - a1) * shift + a0
    root = jnp.sqrt((q / 2) ** 2 + (p / 3) ** 3)
    # The sign that adds magnitudes: no cancellation in w.
    root = jnp.where(jnp.real(jnp.conj(q) * root) >= 0, root, -root)
    w = -q / 2 - root
    u = jnp.where(w == 0, 0.0, jnp.exp(jnp.log(jnp.where(w == 0, 1.0, w)) / 3))
    v = jnp.where(u == 0, 0.0, -p / (3 * jnp.where(u == 0, 1.0, u)))
    omega = jnp.exp(2j * jnp.pi / 3 * jnp.arange(3))
    return omega * u + v / omega - shift


def _newton(roots, a2, a1, a0):
    value = ((roots + a2) * roots + a1) * roots + a0
    slope = (3 * roots + 2 * a2) * roots + a1
    return roots - value / slope


def _polished(a2, a1, a0) -> jax.Array:
    """The eigenvalues: Cardano's, polished by a Newton step on the polynomial, then one
    more that alone is differentiated (from a root, it is the implicit function theorem)."""
    start = jax.lax.stop_gradient(cubic_roots(a2, a1, a0))
    start = jax.lax.stop_gradient(_newton(start, a2, a1, a0))
    return _newton(start, a2, a1, a0)


def of_jacobian(J: jax.Array) -> Stability:
    """The stability of a plateau whose Jacobian of (v, z, p2) is `J`."""
    a2, a1, a0 = characteristic(J)
    roots = _polished(a2, a1, a0)
    # The least damped first (a conjugate pair in either order: their real parts tie).
    order = jnp.lexsort((-roots.imag, -roots.real))
    roots = roots[jax.lax.stop_gradient(order)]
    oscillatory = jnp.abs(roots.imag) > _REAL * jnp.abs(roots)
    first = jnp.argmax(oscillatory)  # 0 where none: masked below
    pair = roots[first]
    any_pair = oscillatory.any()
    return Stability(
        eigenvalues=roots,
        stability_margin=-roots[0].real,
        judder_frequency=jnp.where(any_pair, jnp.abs(pair.imag) / (2 * jnp.pi), 0.0),
        damping_ratio=jnp.where(any_pair, -pair.real / jnp.abs(pair), jnp.nan),
        stable=routh_hurwitz(a2, a1, a0),
        hurwitz=a2 * a1 - a0,
    )


def plateau_stability(p: Params, v, z, p2, x=0.0, friction_model: str = "lugre") -> Stability:
    """The stability of the plateau (v, z, p2) of `p` at travel `x` [m]; NaN for a friction
    model without bristle state."""
    if friction.get(friction_model).state_size == 0:
        nan = jnp.full_like(jnp.asarray(v, dtype=float), jnp.nan)
        return Stability(jnp.full(3, jnp.nan, dtype=complex), nan, nan, nan, nan > 0, nan)
    return of_jacobian(jacobian(v, z, p2, p, x, friction_model))


# The stability's scalar outputs that are metrics of a member (sweep columns).
STABILITY_METRICS = ("stability_margin", "judder_frequency")
