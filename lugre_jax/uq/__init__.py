"""Uncertain inputs: marginal distributions, correlated inputs (a Gaussian copula), and
summaries of what a sweep's members say (statistics with intervals, the probability of
meeting a spec, convergence with the number of members). NumPy and `scipy.special` only:
the sweep's coordinator uses it without JAX."""

from .copula import CorrelationError as CorrelationError
from .copula import GaussianCopula as GaussianCopula
from .distributions import DistributionError as DistributionError
from .distributions import make as make_distribution
from .summary import STATS as STATS
from .summary import describe as describe
from .summary import probability as probability

__all__ = ["CorrelationError", "DistributionError", "GaussianCopula", "STATS", "describe",
           "make_distribution", "probability"]
