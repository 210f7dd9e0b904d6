"""Marginal distributions of uncertain parameters: each maps the unit interval onto its
values through its inverse CDF, so that a Sobol or Latin-hypercube design keeps its
stratification in the parameter's own distribution.

NumPy and `scipy.special` only (the normal CDF and its inverse); `scipy.stats` is left
out of the sweep's process (`sweep/sampling.py` says why) and serves the tests as the
independent reference.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..errors import InputError

# Probability a distribution may put on non-physical values before it is refused: a
# normal load mass with sd comparable to its mean puts mass on m < 0.
NONPHYSICAL_TOLERANCE = 1e-9

# dist → the keys its table takes (all required, but `scale` of the uniform).
KEYS: dict[str, tuple[str, ...]] = {
    "uniform": ("low", "high"),
    "normal": ("mean", "sd"),
    "lognormal": ("median", "sigma"),
    "truncnormal": ("mean", "sd", "low", "high"),
    "triangular": ("low", "mode", "high"),
}
OPTIONAL_KEYS: dict[str, tuple[str, ...]] = {"uniform": ("scale",)}
NAMES = tuple(KEYS)


def _special():
    import scipy.special

    return scipy.special


def clip_unit(u: np.ndarray) -> np.ndarray:
    """u kept off 0 and 1, where an unbounded inverse CDF is infinite (a scrambled Sobol
    point can be 0 in float64)."""
    tiny = np.finfo(float).tiny
    return np.clip(u, tiny, 1.0 - np.finfo(float).epsneg)


@dataclasses.dataclass(frozen=True)
class Uniform:
    """Uniform on [low, high], or log-uniform (`log`: uniform in ln θ)."""

    low: float
    high: float
    log: bool = False

    def ppf(self, u):
        if self.log:
            low, high = np.log(self.low), np.log(self.high)
            return np.exp(low + u * (high - low))
        return self.low + u * (self.high - self.low)

    def cdf(self, x):
        x = np.asarray(x, dtype=float)
        if self.log:
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (np.log(np.maximum(x, 0)) - np.log(self.low)) / np.log(self.high / self.low)
        else:
            t = (x - self.low) / (self.high - self.low)
        return np.clip(t, 0.0, 1.0)

    def dppf(self, x):
        """dθ/du at θ = x (the inverse CDF's slope: 1/pdf)."""
        x = np.asarray(x, dtype=float)
        if self.log:
            return x * np.log(self.high / self.low)
        return np.full_like(x, self.high - self.low)


@dataclasses.dataclass(frozen=True)
class Normal:
    mean: float
    sd: float

    def ppf(self, u):
        return self.mean + self.sd * _special().ndtri(clip_unit(u))

    def cdf(self, x):
        return _special().ndtr((np.asarray(x, dtype=float) - self.mean) / self.sd)

    def dppf(self, x):
        z = (np.asarray(x, dtype=float) - self.mean) / self.sd
        return self.sd * math.sqrt(2 * math.pi) * np.exp(0.5 * z**2)


@dataclasses.dataclass(frozen=True)
class LogNormal:
    """ln θ normal with median `median` and standard deviation `sigma`."""

    median: float
    sigma: float

    def ppf(self, u):
        return self.median * np.exp(self.sigma * _special().ndtri(clip_unit(u)))

    def cdf(self, x):
        x = np.asarray(x, dtype=float)
        with np.errstate(divide="ignore"):
            z = (np.log(np.maximum(x, 0)) - math.log(self.median)) / self.sigma
        return _special().ndtr(z)

    def dppf(self, x):
        x = np.asarray(x, dtype=float)
        z = (np.log(x) - math.log(self.median)) / self.sigma
        return x * self.sigma * math.sqrt(2 * math.pi) * np.exp(0.5 * z**2)


@dataclasses.dataclass(frozen=True)
class TruncNormal:
    """A normal (mean, sd) restricted to [low, high]."""

    mean: float
    sd: float
    low: float
    high: float

    def _standard(self):
        # Mirrored so that the interval's probability is taken in the lower tail, where
        # ndtr keeps its digits (a band far above the mean would round to 1 - 1).
        a, b = (self.low - self.mean) / self.sd, (self.high - self.mean) / self.sd
        flip = a > 0
        if flip:
            a, b = -b, -a
        special = _special()
        return a, b, flip, special.ndtr(a), special.ndtr(b)

    def mass(self) -> float:
        """The normal's probability of [low, high] (its digits kept far in a tail)."""
        _, _, _, pa, pb = self._standard()
        return float(pb - pa)

    def ppf(self, u):
        a, b, flip, pa, pb = self._standard()
        u = np.asarray(u, dtype=float)
        if flip:
            u = 1.0 - u
        z = _special().ndtri(np.clip(pa + u * (pb - pa), pa, pb))
        z = -z if flip else z
        return np.clip(self.mean + self.sd * z, self.low, self.high)

    def cdf(self, x):
        a, b, flip, pa, pb = self._standard()
        z = (np.asarray(x, dtype=float) - self.mean) / self.sd
        if flip:
            z = -z
        t = (_special().ndtr(np.clip(z, a, b)) - pa) / (pb - pa)
        return np.clip(1.0 - t if flip else t, 0.0, 1.0)

    def dppf(self, x):
        _, _, _, pa, pb = self._standard()
        z = (np.asarray(x, dtype=float) - self.mean) / self.sd
        return (pb - pa) * self.sd * math.sqrt(2 * math.pi) * np.exp(0.5 * z**2)


@dataclasses.dataclass(frozen=True)
class Triangular:
    low: float
    mode: float
    high: float

    def ppf(self, u):
        u = np.asarray(u, dtype=float)
        width = self.high - self.low
        c = (self.mode - self.low) / width
        left = self.low + np.sqrt(u * width * (self.mode - self.low))
        right = self.high - np.sqrt((1.0 - u) * width * (self.high - self.mode))
        return np.clip(np.where(u < c, left, right), self.low, self.high)

    def cdf(self, x):
        x = np.clip(np.asarray(x, dtype=float), self.low, self.high)
        width = self.high - self.low
        with np.errstate(divide="ignore", invalid="ignore"):
            left = (x - self.low) ** 2 / (width * (self.mode - self.low))
            right = 1.0 - (self.high - x) ** 2 / (width * (self.high - self.mode))
        return np.where(x <= self.mode, np.nan_to_num(left), np.nan_to_num(right, nan=1.0))

    def dppf(self, x):
        x = np.asarray(x, dtype=float)
        width = self.high - self.low
        with np.errstate(divide="ignore"):
            pdf = np.where(x <= self.mode, 2 * (x - self.low) / (width * (self.mode - self.low)),
                           2 * (self.high - x) / (width * (self.high - self.mode)))  # fmt: skip
            return 1.0 / pdf


Marginal = Uniform | Normal | LogNormal | TruncNormal | Triangular


class DistributionError(InputError):
    """A distribution's keys or values are not valid: `key` names the offending key."""

    def __init__(self, key: str, message: str):
        self.key = key
        super().__init__(message)


def make(dist: str, values: dict[str, float], scale: str = "linear") -> Marginal:
    """The marginal `dist` with its keys `values` (every key of `KEYS[dist]`), checked."""
    v = values
    if dist == "uniform":
        if not v["low"] < v["high"]:
            raise DistributionError("", f"low must be below high, got low = {v['low']:g}, "
                                    f"high = {v['high']:g}")  # fmt: skip
        if scale == "log" and v["low"] <= 0:
            raise DistributionError("low", f"log scale needs low > 0, got {v['low']:g}")
        return Uniform(v["low"], v["high"], log=scale == "log")
    for key in ("sd", "sigma"):
        if key in v and not v[key] > 0:
            raise DistributionError(key, f"must be positive, got {v[key]:g}")
    if "low" in v and not v["low"] < v["high"]:
        raise DistributionError("", f"low must be below high, got low = {v['low']:g}, "
                                f"high = {v['high']:g}")  # fmt: skip
    if dist == "normal":
        return Normal(v["mean"], v["sd"])
    if dist == "lognormal":
        if not v["median"] > 0:
            raise DistributionError("median", f"must be positive, got {v['median']:g}")
        return LogNormal(v["median"], v["sigma"])
    if dist == "truncnormal":
        marginal = TruncNormal(v["mean"], v["sd"], v["low"], v["high"])
        if not marginal.mass() > 1e-300:
            raise DistributionError("", f"[low, high] = [{v['low']:g}, {v['high']:g}] holds "
                                    "no probability of the normal (mean, sd)")  # fmt: skip
        return marginal
    if dist == "triangular":
        if not v["low"] <= v["mode"] <= v["high"]:
            raise DistributionError("mode", f"must lie in [low, high] = [{v['low']:g}, "
                                    f"{v['high']:g}], got {v['mode']:g}")  # fmt: skip
        return Triangular(v["low"], v["mode"], v["high"])
    raise DistributionError("dist", f"unknown distribution {dist!r}")


def mass_below(marginal: Marginal, bound: float) -> float:
    """P(θ <= bound): the probability a distribution puts at or below a physical lower
    bound (the distributions are continuous: < and <= differ by nothing)."""
    if isinstance(marginal, LogNormal) and bound <= 0:
        return 0.0
    return float(marginal.cdf(bound))
