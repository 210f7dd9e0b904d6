"""The sampler: NUTS with Stan's window adaptation from BlackJAX, per chain, the chains
vmapped together; each chain starts in its prior's central half with a dense mass matrix
from the model's curvature there.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ...uq import distributions as dists
from .config import BayesConfig, Prior
from .model import Solves, log_density
from .transforms import dtheta_du, to_theta, to_u


def initial_positions(config: BayesConfig, rng: np.random.Generator) -> np.ndarray:
    """One start per chain: each prior's central half (quantiles 0.25-0.75), so that the
    chains start apart but where the model reaches its gates; noise sd at its scale."""
    z = []
    for prior in config.priors:
        theta = prior.marginal.ppf(rng.uniform(0.25, 0.75, config.chains))
        z.append(to_u(prior, theta))
    for group in config.noise_inferred:
        z.append(np.log(config.noise_scale(group) * rng.uniform(0.5, 1.0, config.chains)))
    return np.stack(z, axis=1)


def initial_inverse_mass(config: BayesConfig, solves: Solves, z0: np.ndarray) -> np.ndarray:
    """Per chain, the inverse of a Gauss-Newton curvature of the log-density at its start
    (the model's Jacobian weighted by the noise, plus the prior's), (chains, dim, dim).

    The likelihood is far narrower than the priors, so an identity start sends the
    warmup's first window to trees of the maximum depth until its step size shrinks; and
    its parameters trade off along ridges (C against the friction), which a dense mass
    matrix follows and a diagonal one does not."""
    d = len(config.priors)
    obs = config.observations
    u = z0[:, :d]
    theta = np.stack([np.asarray(to_theta(p, u[:, i])) for i, p in enumerate(config.priors)],
                     axis=1)  # fmt: skip
    _, jacobian = solves(theta)
    slope = np.stack([dtheta_du(p, u[:, i]) for i, p in enumerate(config.priors)], axis=1)
    sd = np.array([config.noise[c][1] for c in obs.columns])[obs.column]
    weighted = np.nan_to_num(jacobian * slope[:, None, :] / sd[None, :, None])
    prior_curvature = [_prior_curvature(p) for p in config.priors]
    counts = [2.0 * np.sum(np.isin(obs.column, [obs.columns.index(c) for c in
                                                 config.noise_columns(group)]))
              for group in config.noise_inferred]  # fmt: skip
    dim = d + len(counts)
    curvature = np.zeros((len(z0), dim, dim))
    curvature[:, :d, :d] = np.einsum("cki,ckj->cij", weighted, weighted)
    curvature[:, range(dim), range(dim)] += np.asarray(prior_curvature + counts)
    return np.linalg.inv(curvature)


def _prior_curvature(prior: Prior) -> float:
    """The prior's curvature in u: exact where u is normal, a width of order one (the
    logistic map's) otherwise."""
    marginal = prior.marginal
    if isinstance(marginal, dists.LogNormal):
        return 1 / marginal.sigma**2
    if isinstance(marginal, dists.Normal):
        return 1 / marginal.sd**2
    return 0.5


def sample_chains(config: BayesConfig, chains, solves: Solves) -> dict[str, Any]:
    """Chains `chains` (indices into the config's `chains`) in this process, vmapped
    together: each with the key and start it has among all the config's chains, so that
    a group of chains draws the same in any process (`chains`)."""
    import blackjax
    import jax
    import jax.numpy as jnp

    chains = np.asarray(chains, dtype=int)
    logdensity, solves = log_density(config, solves)
    warmup_steps, draws, depth = config.warmup, config.draws, config.max_tree_depth

    def one_chain(key, z0, inverse_mass):
        warm_key, draw_key = jax.random.split(key)
        adaptation = blackjax.window_adaptation(
            blackjax.nuts, logdensity, target_acceptance_rate=config.target_accept,
            is_mass_matrix_diagonal=False, initial_inverse_mass_matrix=inverse_mass,
            max_num_doublings=depth)  # fmt: skip
        (state, parameters), warm_info = adaptation.run(warm_key, z0, num_steps=warmup_steps)
        kernel = blackjax.nuts(logdensity, **parameters)

        def step(state, key):
            state, info = kernel.step(key, state)
            return state, (state.position, state.logdensity, info.is_divergent,
                           info.num_integration_steps, info.num_trajectory_expansions,
                           info.acceptance_rate, info.energy)  # fmt: skip

        _, trace = jax.lax.scan(step, state, jax.random.split(draw_key, draws))
        warm_steps = jnp.sum(warm_info.info.num_integration_steps)
        return trace, parameters["step_size"], warm_steps

    keys = jax.random.split(jax.random.key(config.seed), config.chains)[chains]
    start = time.perf_counter()
    z0 = initial_positions(config, np.random.default_rng(config.seed))[chains]
    inverse_mass = jnp.asarray(initial_inverse_mass(config, solves, z0))
    z0 = jnp.asarray(z0)
    run = jax.jit(jax.vmap(one_chain))
    compiled = run.lower(keys, z0, inverse_mass).compile()
    compile_seconds = time.perf_counter() - start
    calls_before, seconds_before = solves.calls, solves.seconds
    start = time.perf_counter()
    trace, step_size, warm_steps = jax.block_until_ready(compiled(keys, z0, inverse_mass))
    seconds = time.perf_counter() - start
    position, lp, divergent, steps, depth_used, accept, energy = jax.device_get(trace)
    # Each integration step is one gradient (a solve of every condition with its
    # tangents); the chains' initial states add one each.
    gradients = int(np.sum(steps) + np.sum(warm_steps) + len(chains))
    return {
        "z": np.asarray(position),
        "lp": np.asarray(lp),
        "diverging": np.asarray(divergent),
        "n_steps": np.asarray(steps),
        "tree_depth": np.asarray(depth_used),
        "acceptance_rate": np.asarray(accept),
        "energy": np.asarray(energy),
        "step_size": np.asarray(step_size),
        "gradient_evaluations": gradients,
        # Solved members: the vmapped chains solve together until the last one's tree
        # is built, so this exceeds the gradients the chains use.
        "member_solves": solves.calls - calls_before,
        "compile_seconds": compile_seconds,
        "sampling_seconds": seconds,
        # Of which in the solves (the rest: the sampler's own work and the callbacks).
        "solve_seconds": solves.seconds - seconds_before,
        "batch": len(chains),  # the batch the solve is compiled for
    }
