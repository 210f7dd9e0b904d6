"""The sampler's unconstrained space and the priors' densities in it.

θ = exp(u) for a lognormal prior (and exp of a logistic map for a log-uniform one),
θ = low + (high − low)·σ(u) for a prior on [low, high] (truncnormal, triangular,
uniform), θ = u for a normal one; a density in u carries the map's log-Jacobian. An
inferred noise sd is exp(v) with a half-normal prior. The maps follow the prior's
marginal (`uq.distributions`), by its type.

JAX where the log-density differentiates (`to_theta`, `log_prior_u`,
`log_halfnormal_v`), NumPy elsewhere (starts, the mass matrix, the summary).
"""

from __future__ import annotations

import math

import numpy as np

from ...uq import distributions as dists
from .config import BayesConfig, Prior


def kind(prior: Prior) -> str:
    """How θ is reached from the sampler's u: "identity", "log", "logit" (onto
    [low, high]) or "logit_log" (onto [log low, log high], then exp)."""
    marginal = prior.marginal
    if isinstance(marginal, dists.Normal):
        return "identity"
    if isinstance(marginal, dists.LogNormal):
        return "log"
    if isinstance(marginal, dists.Uniform) and marginal.log:
        return "logit_log"
    return "logit"


def _bounds(prior: Prior) -> tuple[float, float]:
    """The interval the logistic map spans (in log θ for "logit_log")."""
    marginal = prior.marginal
    if kind(prior) == "logit_log":
        return math.log(marginal.low), math.log(marginal.high)
    return marginal.low, marginal.high


def to_theta(prior: Prior, u):
    """θ from the sampler's unconstrained u (NumPy or JAX)."""
    import jax
    import jax.numpy as jnp

    map_kind = kind(prior)
    if map_kind == "identity":
        return u
    if map_kind == "log":
        return jnp.exp(u)
    low, high = _bounds(prior)
    inside = low + (high - low) * jax.nn.sigmoid(u)
    return jnp.exp(inside) if map_kind == "logit_log" else inside


def to_u(prior: Prior, theta: np.ndarray) -> np.ndarray:
    map_kind = kind(prior)
    theta = np.asarray(theta, dtype=float)
    if map_kind == "identity":
        return theta
    if map_kind == "log":
        return np.log(theta)
    low, high = _bounds(prior)
    s = ((np.log(theta) if map_kind == "logit_log" else theta) - low) / (high - low)
    return np.log(s) - np.log1p(-s)


def dtheta_du(prior: Prior, u: np.ndarray) -> np.ndarray:
    map_kind = kind(prior)
    if map_kind == "identity":
        return np.ones_like(u)
    theta = np.asarray(to_theta(prior, u))
    if map_kind == "log":
        return theta
    low, high = _bounds(prior)
    s = 1.0 / (1.0 + np.exp(-u))
    slope = (high - low) * s * (1.0 - s)
    return slope * theta if map_kind == "logit_log" else slope


def normal_logpdf(x, mean, sd):
    """The normal's log-density (NumPy or JAX: `sd` a number, or an array of JAX's)."""
    import jax.numpy as jnp

    return -0.5 * ((x - mean) / sd) ** 2 - jnp.log(sd) - 0.5 * math.log(2 * math.pi)


def log_prior_u(prior: Prior, u):
    """log p(θ(u)) + log |dθ/du|: the prior's density in the sampler's space (JAX)."""
    import jax
    import jax.numpy as jnp

    marginal = prior.marginal
    if isinstance(marginal, dists.LogNormal):  # θ = exp(u): u is normal
        return normal_logpdf(u, math.log(marginal.median), marginal.sigma)
    if isinstance(marginal, dists.Normal):
        return normal_logpdf(u, marginal.mean, marginal.sd)
    # The logistic map's log-Jacobian: log(high − low) + log σ(u) + log(1 − σ(u)).
    low, high = _bounds(prior)
    log_jacobian = math.log(high - low) + jax.nn.log_sigmoid(u) + jax.nn.log_sigmoid(-u)
    if isinstance(marginal, dists.Uniform):
        # Uniform in θ (or in log θ for "logit_log"): a density 1/(high − low) there.
        return log_jacobian - math.log(high - low)
    theta = to_theta(prior, u)
    if isinstance(marginal, dists.TruncNormal):
        return (normal_logpdf(theta, marginal.mean, marginal.sd) - math.log(marginal.mass())
                + log_jacobian)  # fmt: skip
    # Triangular: piecewise linear on [low, high], peak at mode.
    a, c, b = marginal.low, marginal.mode, marginal.high
    left = jnp.log(jnp.maximum(2 * (theta - a), 1e-300)) - math.log((b - a) * max(c - a, 1e-300))
    right = jnp.log(jnp.maximum(2 * (b - theta), 1e-300)) - math.log((b - a) * max(b - c, 1e-300))
    return jnp.where(theta <= c, left, right) + log_jacobian


def log_halfnormal_v(v, scale: float):
    """A half-normal(scale) prior on σ = exp(v), with its log-Jacobian v."""
    import jax.numpy as jnp

    sigma = jnp.exp(v)
    return math.log(2.0) + normal_logpdf(sigma, 0.0, scale) + v


def log_jacobian(config: BayesConfig, z: np.ndarray) -> np.ndarray:
    """log |dθ/dz| of every draw z (..., dim): the density in θ is the sampler's less it."""
    total = np.zeros(z.shape[:-1])
    for i, prior in enumerate(config.priors):
        u = z[..., i]
        map_kind = kind(prior)
        if map_kind == "log":
            total += u
        elif map_kind != "identity":
            low, high = _bounds(prior)
            s = -np.logaddexp(0, -u) - np.logaddexp(0, u)  # log σ(u) + log(1 − σ(u))
            total += math.log(high - low) + s
            if map_kind == "logit_log":  # θ = exp(·): its log θ more
                total += np.log(np.asarray(to_theta(prior, u)))
    total += z[..., len(config.priors) :].sum(axis=-1)
    return total


def draws_by_name(config: BayesConfig, z: np.ndarray) -> dict[str, np.ndarray]:
    """The draws of every sampled quantity in its own units, (chains, draws) each."""
    out = {}
    for i, prior in enumerate(config.priors):
        out[prior.name] = np.asarray(to_theta(prior, z[..., i]))
    for k, group in enumerate(config.noise_inferred):
        out[f"sd_{group}"] = np.exp(z[..., len(config.priors) + k])
    return out
