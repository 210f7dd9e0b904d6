"""Local sensitivities by forward-mode autodiff through the stiff solve.

Forward mode suits this problem: 4 states and a handful of parameters. `jax.jacfwd` pushes
one tangent per parameter through every step of the solve; the primal solve is shared.
The step-size controller's decisions are not differentiated (diffrax stops their
gradient, and so does `slot_loop.py`), so the derivatives are those of the discretization
with its steps fixed, which converge to the true ones with the tolerance (tests compare
them with the implicit-function-theorem derivatives of `steady_state` and with finite
differences).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp

from ..model.params import Params
from .columns import derivative_name, elasticity_name
from .member import member_metrics
from .settings import Numbers, SolverSettings, Structure


def member_metrics_with_jacobian(
    params: Params, structure: Structure, numbers: Numbers, metrics: tuple[str, ...],
    wrt: tuple[str, ...],
) -> dict[str, jax.Array]:
    """All metrics of one member, plus d(metric)/d(param) and elasticities for each pair."""
    structure = dataclasses.replace(structure, adjoint="forward")
    theta = jnp.stack([jnp.asarray(getattr(params, name), dtype=float) for name in wrt])

    def outputs(values):
        member = eqx.tree_at(lambda p: [getattr(p, n) for n in wrt], params, list(values))
        out = member_metrics(member, structure, numbers)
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
    """Metrics and their derivatives for every member of a batch (leaves of shape (N,))."""
    structure, numbers = settings.structure(), settings.numbers()
    return jax.vmap(member_metrics_with_jacobian, in_axes=(0, None, None, None, None))(
        params, structure, numbers, metrics, wrt
    )
