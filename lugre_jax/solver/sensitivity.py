"""Local sensitivities by forward-mode autodiff through the stiff solve.

Forward mode suits this problem: 4 states and a handful of parameters. `jax.jacfwd` pushes
one tangent per parameter through every step of the diffrax solve (`diffrax.ForwardMode`);
the primal solve is shared. The step-size controller's decisions are not differentiated
(diffrax stops their gradient), so the derivatives are those of the discretization with
its steps fixed, which converge to the true ones with the tolerance (tests compare them
with the implicit-function-theorem derivatives of `steady_state` and with finite
differences).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..model.params import Params
from .member import run_member
from .settings import SolverSettings


def derivative_name(metric: str, param: str) -> str:
    return f"d_{metric}_d_{param}"


def elasticity_name(metric: str, param: str) -> str:
    return f"e_{metric}_{param}"


def run_member_with_jacobian(
    params: Params, settings: SolverSettings, metrics: tuple[str, ...], wrt: tuple[str, ...]
) -> dict[str, jax.Array]:
    """All metrics of one member, plus d(metric)/d(param) and elasticities for each pair."""
    settings = dataclasses.replace(settings, adjoint="forward")
    theta = jnp.stack([jnp.asarray(getattr(params, name), dtype=float) for name in wrt])

    def outputs(values):
        member = eqx.tree_at(lambda p: [getattr(p, n) for n in wrt], params, list(values))
        out = run_member(member, settings)
        return jnp.stack([out[m] for m in metrics]), out

    jac, out = jax.jacfwd(outputs, has_aux=True)(theta)
    result = dict(out)
    for i, metric in enumerate(metrics):
        for j, name in enumerate(wrt):
            d = jac[i, j]
            result[derivative_name(metric, name)] = d
            result[elasticity_name(metric, name)] = d * theta[j] / out[metric]
    return result


@eqx.filter_jit
def run_batch_with_jacobian(
    params: Params, settings: SolverSettings, metrics: tuple[str, ...], wrt: tuple[str, ...]
) -> dict[str, jax.Array]:
    """`run_member_with_jacobian` for every member of a batch (leaves of shape (N,))."""
    return jax.vmap(run_member_with_jacobian, in_axes=(0, None, None, None))(
        params, settings, metrics, wrt
    )
