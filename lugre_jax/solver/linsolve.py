"""Linear solvers for the 4×4 Newton systems of the implicit stages.

lineax's LU calls LAPACK through `lu_factor`/`lu_solve`; under `vmap` on CPU that is one
small LAPACK call per member and per solve, which dominated the cost of a step (measured:
`benchmarks/`). Here the inverse is formed once per Jacobian by Gauss-Jordan elimination
with partial pivoting, unrolled into elementwise operations, so a batch is solved with
wide vector instructions; each Newton iteration is then a 4×4 matrix-vector product.
"""

from __future__ import annotations

import math
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np


class _Structures(eqx.Module):
    """The operator's output and input structures (leaves' shapes and dtypes, and their
    trees), static: what a solver's state needs to flatten a vector and shape a solution.

    A copy of the small part of lineax 0.1.1's private module `_solver/misc.py`
    (`pack_structures`, `ravel_vector`, `unravel_solution`, `transpose_packed_structures`)
    that these solvers use, so that an upgrade of lineax cannot break them silently."""

    out_leaves: tuple = eqx.field(static=True)
    out_tree: Any = eqx.field(static=True)
    in_leaves: tuple = eqx.field(static=True)
    in_tree: Any = eqx.field(static=True)

    def transpose(self) -> _Structures:
        return _Structures(self.in_leaves, self.in_tree, self.out_leaves, self.out_tree)


def _leaves(structure) -> tuple[tuple, Any]:
    leaves, tree = jax.tree.flatten(structure)
    return tuple((tuple(leaf.shape), jnp.dtype(leaf.dtype)) for leaf in leaves), tree


def pack_structures(operator: lx.AbstractLinearOperator) -> _Structures:
    """The structures of `operator` (its `out_structure` and `in_structure`)."""
    return _Structures(*_leaves(operator.out_structure()), *_leaves(operator.in_structure()))


def ravel_vector(vector, structures: _Structures) -> jax.Array:
    """`vector` (of the operator's output structure) as one flat array, in leaf order."""
    if jax.tree.structure(vector) != structures.out_tree or any(
        jnp.shape(leaf) != shape for leaf, (shape, _) in
        zip(jax.tree.leaves(vector), structures.out_leaves, strict=True)
    ):  # fmt: skip
        raise ValueError("vector does not match the operator's output structure")
    leaves = jax.tree.leaves(vector)
    dtype = jnp.result_type(*leaves)
    return jnp.concatenate([jnp.asarray(leaf, dtype).reshape(-1) for leaf in leaves])


def unravel_solution(solution: jax.Array, structures: _Structures):
    """A flat solution in the operator's input structure."""
    sizes = [math.prod(shape) for shape, _ in structures.in_leaves]
    splits = jnp.split(solution, np.cumsum(sizes[:-1]).tolist())
    shaped = [part.reshape(shape).astype(dtype)
              for part, (shape, dtype) in zip(splits, structures.in_leaves, strict=True)]
    return jax.tree.unflatten(structures.in_tree, shaped)


def transpose_packed_structures(structures: _Structures) -> _Structures:
    """The structures of the transposed operator."""
    return structures.transpose()


def small_inverse(matrix):
    """Inverse of a small square matrix by unrolled Gauss-Jordan with partial pivoting."""
    n = matrix.shape[0]
    rows = list(jnp.concatenate([matrix, jnp.eye(n, dtype=matrix.dtype)], axis=1))
    for k in range(n):
        # Bring the largest |entry| of column k (rows k..n-1) to row k, by selects only.
        for r in range(k + 1, n):
            swap = jnp.abs(rows[r][k]) > jnp.abs(rows[k][k])
            rows[k], rows[r] = jnp.where(swap, rows[r], rows[k]), jnp.where(swap, rows[k], rows[r])
        rows[k] = rows[k] / rows[k][k]
        for r in range(n):
            if r != k:
                rows[r] = rows[r] - rows[r][k] * rows[k]
    return jnp.stack(rows)[:, n:]


class SmallInverse(lx.AbstractLinearSolver):
    """Solves square systems with a precomputed explicit inverse (for n ≲ 8)."""

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        if operator.in_size() != operator.out_size():
            raise ValueError("SmallInverse needs a square operator")
        return small_inverse(operator.as_matrix()), pack_structures(operator)

    def compute(self, state, vector, options):
        del options
        inverse, packed = state
        solution = inverse @ ravel_vector(vector, packed)
        result = lx.RESULTS.where(
            jnp.all(jnp.isfinite(solution)), lx.RESULTS.successful, lx.RESULTS.singular
        )
        return unravel_solution(solution, packed), result, {}

    def transpose(self, state, options):
        inverse, packed = state
        return (inverse.T, transpose_packed_structures(packed)), {}

    def conj(self, state, options):
        inverse, packed = state
        return (inverse.conj(), packed), {}

    def assume_full_rank(self):
        return True


# The Newton matrix of the cylinder, M = I − h·γ·J, keeps the zeros of the Jacobian J of
# `cylinder.rates` for every friction model (tested in tests/test_linsolve.py): ẋ depends
# on v only, v̇ not on x, ż on (v, z) only and ṗ2 not on z. Indices (row, column):
_ZEROS = ((0, 2), (0, 3), (1, 0), (2, 0), (2, 3), (3, 2))
_ENTRIES = ((0, 0), (0, 1), (1, 1), (1, 2), (1, 3), (2, 1), (2, 2), (3, 0), (3, 1), (3, 3))


def _factor(e):
    """Eliminate x, z and p2 into v: with D = M[(x, z, p2)] lower triangular, the Schur
    complement onto v is a scalar. Only M's diagonal entries for z and p2 (≥ 1 for the
    cylinder: J_zz, J_pp ≤ 0) and that scalar are divided by, so no pivoting is needed."""
    i00, i22, i33 = 1 / e[0, 0], 1 / e[2, 2], 1 / e[3, 3]
    w0 = e[0, 1] * i00
    w2 = e[2, 1] * i22
    w3 = (e[3, 1] - e[3, 0] * w0) * i33
    inv_schur = 1 / (e[1, 1] - e[1, 2] * w2 - e[1, 3] * w3)
    return i00, i22, i33, w0, w2, w3, inv_schur


def _factor_transposed(e):
    """The same elimination for Mᵀ (D upper triangular): back substitution instead."""
    i00, i22, i33 = 1 / e[0, 0], 1 / e[2, 2], 1 / e[3, 3]
    w3 = e[1, 3] * i33
    w2 = e[1, 2] * i22
    w0 = -e[3, 0] * w3 * i00
    inv_schur = 1 / (e[1, 1] - e[0, 1] * w0 - e[2, 1] * w2 - e[3, 1] * w3)
    return i00, i22, i33, w0, w2, w3, inv_schur


class CylinderSolve(lx.AbstractLinearSolver):
    """Solves the cylinder's Newton systems by its sparsity: ~20 flops per solve and a
    handful per factorization, against a dense 4×4 inverse (`python -m
    benchmarks.profile_step --linear-solver` compares them). Entries outside the pattern
    are ignored, which is exact for the cylinder; for another matrix it would make the
    chord iteration slower, not its fixed point wrong, since the residual is always
    evaluated exactly."""

    def init(self, operator: lx.AbstractLinearOperator, options: dict[str, Any]):
        del options
        if operator.in_size() != 4 or operator.out_size() != 4:
            raise ValueError("CylinderSolve is for the 4×4 Newton systems of the cylinder")
        matrix = operator.as_matrix()
        entries = {ij: matrix[ij] for ij in _ENTRIES}
        return _Factored(entries, _factor(_Entries(entries)), False), pack_structures(operator)

    def compute(self, state, vector, options):
        del options
        factored, packed = state
        i00, i22, i33, w0, w2, w3, inv_schur = factored.factors
        e = _Entries(factored.entries)
        r = ravel_vector(vector, packed)
        if not factored.transposed:
            u0 = r[0] * i00
            u2 = r[2] * i22
            u3 = (r[3] - e[3, 0] * u0) * i33
            d1 = (r[1] - e[1, 2] * u2 - e[1, 3] * u3) * inv_schur
        else:
            u3 = r[3] * i33
            u2 = r[2] * i22
            u0 = (r[0] - e[3, 0] * u3) * i00
            d1 = (r[1] - e[0, 1] * u0 - e[2, 1] * u2 - e[3, 1] * u3) * inv_schur
        # Materialized before they are combined: XLA would otherwise fuse the elimination
        # into the stack below and repeat it for each of the 4 components (and, under
        # `jvp`, for each tangent: measured 28 µs against 5 µs per solve of 4 tangents).
        u0, u2, u3, d1 = jax.lax.optimization_barrier((u0, u2, u3, d1))
        solution = jnp.stack([u0 - w0 * d1, d1, u2 - w2 * d1, u3 - w3 * d1])
        result = lx.RESULTS.where(
            jnp.all(jnp.isfinite(solution)), lx.RESULTS.successful, lx.RESULTS.singular
        )
        return unravel_solution(solution, packed), result, {}

    def transpose(self, state, options):
        factored, packed = state
        transposed = not factored.transposed
        factor = _factor_transposed if transposed else _factor
        entries = factored.entries
        factored = _Factored(entries, factor(_Entries(entries)), transposed)
        return (factored, transpose_packed_structures(packed)), {}

    def conj(self, state, options):
        return state, {}

    def assume_full_rank(self):
        return True


class _Factored(eqx.Module):
    entries: dict
    factors: tuple
    transposed: bool = eqx.field(static=True)


class _Entries:
    """M[i, j] over the stored entries; the structural zeros read as 0."""

    def __init__(self, entries):
        self.entries = entries

    def __getitem__(self, ij):
        return self.entries.get(ij, 0.0)
