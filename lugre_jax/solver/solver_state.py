"""The state of a diffrax solver (a pytree, e.g. FSAL's f) as rows of a slot loop's state
matrix, and back (`slot_loop.py`; `slots.state_size` asks it for solvers other than the
fused ones), and what the loop does with it around a step: the kept Jacobians of a fused
solver with `jacobian_reuse` are rebuilt by the loop, a few lanes at a time, and outlive a
rejected step."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model import friction
from ..model.params import Params
from .settings import FUSED_SOLVERS, SolverSettings, Structure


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
        # Jacobian reuse: the loop rebuilds due Jacobians (`refresh`) and keeps them, and
        # the flags that say when, through a rejected step (`merge`, `retry`).
        self.reuse = structure.solver in FUSED_SOLVERS and structure.jacobian_reuse > 0
        if self.reuse:
            self._solver = make_solver(structure, numbers, in_loop=True)
            self._f0_rows = len(jax.tree.leaves(shapes.f0))
            self._urgent_row = self.size - 1
            assert shapes._fields[-1] == "urgent"

    def pack(self, state) -> tuple:
        return tuple(jnp.asarray(leaf, jnp.float64) for leaf in jax.tree.leaves(state))

    def unpack(self, rows):
        leaves = [jnp.asarray(rows[i]).astype(dtype) for i, dtype in enumerate(self.dtypes)]
        return jax.tree.unflatten(self.tree, leaves)

    def refresh(self, rows: tuple, vector_field, t0, t1, y0: tuple, p, running) -> tuple:
        """The rows of a batch of W lanes (each (W,)) before their steps from t0 to t1: the
        due Jacobians rebuilt (`fused.refresh_jacobians`); unchanged without reuse."""
        if not self.reuse:
            return rows
        from .fused import refresh_jacobians

        state = refresh_jacobians(self._solver, vector_field, t0, t1, y0, p,
                                  self.unpack(rows), running)  # fmt: skip
        return self.pack(state)

    def retry(self, rows: tuple):
        """Whether a lane's step (its new rows) is retried at the same h with a fresh
        Jacobian (None: never, without reuse)."""
        return rows[self._urgent_row] > 0 if self.reuse else None

    def merge(self, keep, running, new, old):
        """The rows after an attempted step ((size, W) arrays): the new f where the step is
        kept; the Jacobian and its flags wherever the lane ran, kept or not."""
        rows = jnp.arange(self.size)[:, None]
        return jnp.where(keep | ((rows >= self._f0_rows) & running), new, old)
