"""Many members at once: a batch of `Params` → one compiled, vmapped solve (the chunked
path: the bench's peer of the slot loop, `bench.solvers.Chunks`)."""

from __future__ import annotations

from collections.abc import Mapping

import equinox as eqx
import jax
import numpy as np

from ..compiled import exported
from ..model.params import ALL_NAMES, Params, check_name, columns_example
from .member import member_metrics, run_member
from .settings import Numbers, SolverSettings, Structure


def stack(members: Mapping[str, np.ndarray], base: Params | None = None) -> Params:
    """A batch of members: every leaf a float64 array of shape (N,).

    `members` maps parameter names to equal-length arrays; the others come from `base`
    (default Table 1). Values are validated (a `ParameterError` names the first bad one).
    """
    base = Params() if base is None else base
    for name in members:
        check_name(name)
    lengths = {len(np.atleast_1d(v)) for v in members.values()}
    if len(lengths) > 1:
        raise ValueError(f"members have different lengths: {sorted(lengths)}")
    n = lengths.pop() if lengths else 1
    columns = {
        name: np.broadcast_to(
            np.asarray(members.get(name, getattr(base, name)), dtype=np.float64), (n,)
        ).copy()
        for name in ALL_NAMES
    }
    return Params(**columns)


@eqx.filter_jit
def run_batch(params: Params, settings: SolverSettings) -> dict[str, jax.Array]:
    """Metrics of every member of a batch (leaves of shape (N,)); one status each."""
    return jax.vmap(run_member, in_axes=(0, None))(params, settings)


_batch_solvers: dict = {}


def batch_solver(structure: Structure, size: int, numbers: Numbers, sensitivity=None):
    """A function of ({name: (size,) float64 array}, numbers) → metrics, compiled once per
    (structure, size, sensitivity) in this process, and exported for the next one.

    `sensitivity` is None or (metrics, wrt) for derivative columns.
    """
    key = (structure, size, sensitivity)
    if key not in _batch_solvers:
        from .sensitivity import member_metrics_with_jacobian

        def fn(columns: dict, numbers: Numbers):
            def one(p):
                if sensitivity is None:
                    return member_metrics(p, structure, numbers)
                return member_metrics_with_jacobian(p, structure, numbers, *sensitivity)

            return jax.vmap(one)(Params(**columns))

        example = (columns_example((size,)), numbers.example())
        _batch_solvers[key] = exported("batch", lambda: fn, example, key)
    return _batch_solvers[key]


def batch_solver_loaded(structure: Structure, size: int, sensitivity=None) -> bool:
    """Whether this process has `batch_solver(structure, size, ..., sensitivity)` already."""
    return (structure, size, sensitivity) in _batch_solvers
