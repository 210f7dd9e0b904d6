"""Correlated inputs: a Gaussian copula with given Spearman rank correlations.

Each member's point depends on its own unit-cube point only, u → Φ(L·Φ⁻¹(u)) with L the
Cholesky factor of the normal correlation matrix, so that a sweep's members are the same
however they are generated, resumed or extended (a rank reordering of the whole sample,
such as Iman-Conover, would move every point when members are added). The marginals are
untouched: each column stays uniform on [0, 1) before its inverse CDF. For a Gaussian
copula the Spearman correlation ρ_S and the normal correlation r are related exactly by
r = 2·sin(π·ρ_S / 6).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import InputError


class CorrelationError(InputError):
    """The correlations cannot form a copula (the message says why)."""


def pearson_from_spearman(rho: float) -> float:
    return 2.0 * math.sin(math.pi * rho / 6.0)


def spearman_from_pearson(r: float) -> float:
    return 6.0 / math.pi * math.asin(r / 2.0)


@dataclasses.dataclass(frozen=True)
class GaussianCopula:
    """`pairs`: (name, name, Spearman ρ) over `names` (the sweep's varied parameters, in
    column order); pairs not given are uncorrelated."""

    names: tuple[str, ...]
    pairs: tuple[tuple[str, str, float], ...]

    def normal_matrix(self) -> np.ndarray:
        index = {name: i for i, name in enumerate(self.names)}
        r = np.eye(len(self.names))
        for a, b, rho in self.pairs:
            r[index[a], index[b]] = r[index[b], index[a]] = pearson_from_spearman(rho)
        return r

    def cholesky(self) -> np.ndarray:
        try:
            return np.linalg.cholesky(self.normal_matrix())
        except np.linalg.LinAlgError:
            raise CorrelationError(
                "the correlations do not form a positive definite matrix (no joint "
                "distribution has them): weaken some of them"
            ) from None

    def apply(self, u: np.ndarray) -> np.ndarray:
        """(n, d) points of the unit cube → (n, d) points with these rank correlations and
        uniform marginals."""
        import scipy.special

        from .distributions import clip_unit

        z = scipy.special.ndtri(clip_unit(u))
        return scipy.special.ndtr(z @ self.cholesky().T)


def validate_pairs(pairs, varied: tuple[str, ...]) -> GaussianCopula:
    """A copula over `varied` from [name, name, ρ] triples; `CorrelationError` names the
    first problem (a name that is not varied, ρ outside (-1, 1), a pair given twice, a
    matrix that is not positive definite)."""
    seen = set()
    out = []
    for a, b, rho in pairs:
        for name in (a, b):
            if name not in varied:
                raise CorrelationError(
                    f"'{name}' is not a varied parameter (varied: {', '.join(varied)})"
                )
        if a == b:
            raise CorrelationError(f"a pair correlates '{a}' with itself")
        if not -1.0 < rho < 1.0:
            raise CorrelationError(f"the correlation of {a} and {b} must lie in (-1, 1), "
                                   f"got {rho:g}")  # fmt: skip
        key = frozenset((a, b))
        if key in seen:
            raise CorrelationError(f"the pair {a}, {b} is given twice")
        seen.add(key)
        out.append((a, b, float(rho)))
    copula = GaussianCopula(tuple(varied), tuple(out))
    copula.cholesky()
    return copula
