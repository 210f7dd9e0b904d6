"""The model a Bayesian calibration samples: its predictions of the measurements from
one vmapped solve of every condition, and the log-density of the sampler's z.

Each log-density evaluation solves every measurement condition as one vmapped batch;
its gradient is forward-mode autodiff through that solve (one tangent per inferred model
parameter: a handful, so cheaper than the reverse-mode adjoint), handed to the sampler's
`jax.grad` as a custom VJP. Gate times alone are solved by `solver/gate_loop.py` (only
what they need, up to the last gate), anything else by the sweeps' `member_metrics`.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from ...model.names import DEFAULTS, SIGNS
from ...solver.settings import SolverSettings
from .config import TRAJECTORY_COLUMNS, BayesConfig
from .transforms import log_halfnormal_v, log_prior_u, normal_logpdf, to_theta


def _settings(config: BayesConfig) -> SolverSettings:
    return dataclasses.replace(config.simulation, adjoint="forward")


def predictor(config: BayesConfig, *, general: bool = False):
    """θ (the inferred model parameters, in `config.inferred` order) → the model's value
    of every observation, from one vmapped solve of all the conditions (JAX).

    `general`: solve by `member_metrics` even where the gate loop would serve (to compare
    the two, `benchmarks/gate_loop.py`)."""
    import jax
    import jax.numpy as jnp

    from ...model.params import Params
    from ...solver import gate_loop
    from ...solver.member import simulate_traced

    obs = config.observations
    settings = _settings(config)
    structure, numbers = settings.structure(), settings.numbers()
    base = Params.from_mapping(config.base)
    names = config.inferred
    conditions = {k: jnp.asarray(v) for k, v in obs.conditions.items()}
    trajectory = any(c in TRAJECTORY_COLUMNS for c in obs.columns)
    column, condition = np.asarray(obs.column), np.asarray(obs.condition)
    times = jnp.asarray(np.nan_to_num(obs.time))

    # Gate times alone (the paper's data): a loop that computes only those, and stops at
    # the last gate; anything else: the general solve.
    gates_only = not (trajectory or general) and gate_loop.supports(structure, obs.columns)

    def solve_condition(theta, condition_values):
        member = base.replace(**condition_values, **{n: theta[i] for i, n in enumerate(names)})
        if trajectory:
            return simulate_traced(member, structure, numbers)
        if gates_only:
            return gate_loop.gate_metrics(member, structure, numbers), None
        from ...solver.member import member_metrics

        return member_metrics(member, structure, numbers), None

    def predict(theta):
        if conditions:
            metrics, traj = jax.vmap(solve_condition, in_axes=(None, 0))(theta, conditions)
        else:  # one condition: a batch of one
            metrics, traj = jax.tree.map(lambda x: x[None], solve_condition(theta, {}))
        out = jnp.zeros(len(column))
        for i, name in enumerate(obs.columns):
            rows = np.flatnonzero(column == i)
            if name in TRAJECTORY_COLUMNS:
                values = jax.vmap(jnp.interp)(times[rows], traj["t"][condition[rows]],
                                              traj[name][condition[rows]])  # fmt: skip
            else:
                values = metrics[name][condition[rows]]
            out = out.at[rows].set(values)
        return out

    return predict


class Solves:
    """The model's values and their Jacobian in θ for a batch of θ: one vmapped solve of
    every condition with a tangent per inferred parameter, compiled once per batch size.

    The sampler calls it through `jax.pure_callback`, so that the solve is compiled as a
    program of its own, once, and kept by the persistent cache: inlined, it is compiled
    into each of the sampler's copies of the log-density's gradient (the warmup's initial
    state and kernel, the draws' kernel), each as costly as this whole program
    (docs/sensitivities.md, "Bayesian calibration", has the compile times).
    """

    def __init__(self, config: BayesConfig):
        import jax

        predict = predictor(config)
        self.n_observations = len(config.observations.value)
        self.dim = len(config.priors)

        def values_and_jacobian(theta):
            jacobian, values = jax.jacfwd(lambda t: (lambda y: (y, y))(predict(t)),
                                          has_aux=True)(theta)  # fmt: skip
            return values, jacobian

        self._batched = jax.jit(jax.vmap(values_and_jacobian))
        self._compiled: dict[int, Any] = {}
        self.calls = 0  # members solved
        self.seconds = 0.0  # in the compiled solve, compiles not included

    def __call__(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        import jax

        theta = np.asarray(theta, dtype=np.float64)
        flat = np.ascontiguousarray(theta.reshape(-1, self.dim))
        # Compiled ahead for its shape: the arrays a callback receives and the caller's
        # own would otherwise make `jit` trace and compile the solve twice.
        if len(flat) not in self._compiled:
            spec = jax.ShapeDtypeStruct(flat.shape, np.float64)
            self._compiled[len(flat)] = self._batched.lower(spec).compile()
        start = time.perf_counter()
        values, jacobian = jax.device_get(self._compiled[len(flat)](flat))
        self.seconds += time.perf_counter() - start
        self.calls += len(flat)
        lead = theta.shape[:-1]
        return (np.asarray(values).reshape(*lead, self.n_observations),
                np.asarray(jacobian).reshape(*lead, self.n_observations, self.dim))  # fmt: skip


def log_density(config: BayesConfig, solves: Solves | None = None, *, gradient: bool = True):
    """(log-density of the sampler's z, `Solves`): z holds u per inferred parameter, then
    log σ per inferred noise; the density is the posterior's up to a constant, with its
    gradient by forward-mode autodiff through the batched solve (a custom VJP).

    `gradient=False`: the density alone, its solve inlined (pure JAX, no tangents), for a
    gradient-free sampler (`benchmarks/bayes.py`'s emcee)."""
    import jax
    import jax.numpy as jnp

    obs = config.observations
    if not gradient:
        return _log_density(config, predictor(config)), None
    solves = Solves(config) if solves is None else solves
    d, n = len(config.priors), len(obs.value)
    shapes = (jax.ShapeDtypeStruct((n,), jnp.float64), jax.ShapeDtypeStruct((n, d), jnp.float64))

    def values_and_jacobian(theta):
        # Batched (the chains under vmap) into one call, one vmapped solve.
        return jax.pure_callback(solves, shapes, theta, vmap_method="broadcast_all")

    @jax.custom_vjp
    def model(theta):
        return values_and_jacobian(theta)[0]

    def model_fwd(theta):
        return values_and_jacobian(theta)

    def model_bwd(jacobian, cotangent):
        # A gate never reached gives NaN values and tangents; its observation makes the
        # density -inf, and its NaN tangent must not spoil the others' gradient.
        return (jnp.where(jnp.isfinite(jacobian), jacobian, 0.0).T @ cotangent,)

    model.defvjp(model_fwd, model_bwd)
    return _log_density(config, model), solves


def _log_density(config: BayesConfig, model):
    import jax.numpy as jnp

    obs = config.observations
    d = len(config.priors)
    column = jnp.asarray(obs.column)
    value = jnp.asarray(obs.value)
    fixed_sd = np.array([config.noise[c][1] if config.noise[c][0] == "sd" else np.nan
                         for c in obs.columns])  # fmt: skip
    # Per inferred noise: the columns it is the sd of, and its prior's scale.
    inferred_noise = [([obs.columns.index(c) for c in config.noise_columns(group)],
                       config.noise_scale(group)) for group in config.noise_inferred]  # fmt: skip
    signs = [(i, SIGNS.get(p.name)) for i, p in enumerate(config.priors)]
    names = config.inferred
    fixed = {**DEFAULTS, **config.base}

    def physical(theta):
        ok = jnp.array(True)
        for i, sign in signs:
            if sign == "positive":
                ok &= theta[i] > 0
            elif sign == "non-negative":
                ok &= theta[i] >= 0
        if "Fc" in names or "Fs" in names:  # Fc <= Fs (names.py)
            fc = theta[names.index("Fc")] if "Fc" in names else fixed["Fc"]
            fs = theta[names.index("Fs")] if "Fs" in names else fixed["Fs"]
            ok &= fc <= fs
        return ok

    def logdensity(z):
        u, log_sd = z[:d], z[d:]
        theta = jnp.stack([to_theta(p, u[i]) for i, p in enumerate(config.priors)])
        lp = sum(log_prior_u(p, u[i]) for i, p in enumerate(config.priors))
        sd = jnp.asarray(fixed_sd)
        for k, (cols, scale) in enumerate(inferred_noise):
            lp = lp + log_halfnormal_v(log_sd[k], scale)
            sd = sd.at[np.asarray(cols)].set(jnp.exp(log_sd[k]))
        ok = physical(theta)
        # A non-physical θ is never solved: the solve sees a safe stand-in, the density -inf.
        safe = jnp.where(ok, theta, jnp.stack([jnp.asarray(float(p.marginal.ppf(0.5)))
                                               for p in config.priors]))  # fmt: skip
        predicted = model(safe)
        # A gate not reached (NaN) makes the density -inf; the measured value stands in
        # for it so that no NaN reaches the gradient through the branch not taken.
        finite = ok & jnp.all(jnp.isfinite(predicted))
        predicted = jnp.where(jnp.isfinite(predicted), predicted, value)
        loglik = jnp.sum(normal_logpdf(value, predicted, sd[column]))
        return jnp.where(finite, lp + loglik, -jnp.inf)

    return logdensity
