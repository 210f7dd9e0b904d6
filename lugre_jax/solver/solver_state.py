"""The state of a diffrax solver (a pytree, e.g. FSAL's f) as rows of a slot loop's state
matrix, and back (`slot_loop.py`; `slots.state_size` asks it for solvers other than
`FusedKvaerno3`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import friction
from ..model.params import Params
from .settings import SolverSettings, Structure


class SolverState:
    """The solver's state (a pytree, e.g. FSAL's f) as rows of float64, and back."""

    def __init__(self, structure: Structure):
        from .solve import make_solver, term

        numbers = SolverSettings().numbers()
        solver, vector_field = make_solver(structure, numbers), term(friction.get("lugre"))
        zero = jnp.zeros(())
        shapes = jax.eval_shape(
            lambda p: solver.init(vector_field, zero, zero + 1e-3, (zero,) * 4, p), Params()
        )
        leaves, self.tree = jax.tree.flatten(shapes)
        self.dtypes = [leaf.dtype for leaf in leaves]
        self.size = len(leaves)

    def pack(self, state) -> tuple:
        return tuple(jnp.asarray(leaf, jnp.float64) for leaf in jax.tree.leaves(state))

    def unpack(self, rows):
        leaves = [jnp.asarray(rows[i]).astype(dtype) for i, dtype in enumerate(self.dtypes)]
        return jax.tree.unflatten(self.tree, leaves)
