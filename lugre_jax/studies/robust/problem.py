"""The sample-average objective and constraints on the scaled design, with their exact
gradients."""

from __future__ import annotations

import math

import numpy as np

from ...solver.columns import derivative_name
from ...uq import summary as uq_summary
from .config import RobustConfig
from .sample import Sample
from .statistics import smooth_probability, statistic

UNDEFINED_OBJECTIVE = 1e6  # scaled objective where no member has the metric
# A constraint met to within this much probability is met: SLSQP's iterates sit on an
# active constraint to about 1e-8, on either side.
FEASIBILITY_TOLERANCE = 1e-6
FIRST_STEP = 0.1  # the first step's length in the scaled design box [0, 1]^k


def _gradients(columns, metric: str, names) -> np.ndarray:
    return np.column_stack([columns[derivative_name(metric, p)] for p in names])


class Problem:
    """The SAA objective and constraints on the scaled design x ∈ [0, 1]^k, with their
    exact gradients; one batched solve per new x (cached)."""

    def __init__(self, config: RobustConfig, sample: Sample):
        self.config, self.sample = config, sample
        self.cache: dict[tuple, dict] = {}
        self.scale: float | None = None
        self.taus: list[float] | None = None
        self.evaluations: list[dict] = []

    def design(self, x) -> dict[str, float]:
        x = np.clip(np.asarray(x, dtype=float), 0, 1)
        return {v.name: v.from_unit(float(xi))
                for v, xi in zip(self.config.variables, x, strict=True)}  # fmt: skip

    def evaluate(self, x) -> dict:
        key = tuple(np.round(np.asarray(x, dtype=float), 15))
        if key in self.cache:
            return self.cache[key]
        config = self.config
        design = self.design(x)
        columns = self.sample.solve(design)
        x = np.clip(np.asarray(x, dtype=float), 0, 1)
        chain = np.array([v.dvalue_dunit(float(xi))
                          for v, xi in zip(config.variables, x, strict=True)])  # fmt: skip
        obj = config.objective
        gradients = {m: _gradients(columns, m, config.names)
                     for m in {obj.metric, *(c.metric for c in config.constraints)}}  # fmt: skip
        value, grad = statistic(columns[obj.metric], gradients[obj.metric], obj.stat)
        if self.taus is None:  # τ from the spread at the start
            self.taus = [config.smoothing * max(float(np.nanstd(columns[c.metric])), 1e-300)
                         for c in config.constraints]  # fmt: skip
        probabilities = [smooth_probability(columns[c.metric], gradients[c.metric], c.low, c.high,
                                            tau)
                         for c, tau in zip(config.constraints, self.taus, strict=True)]  # fmt: skip
        exact = [uq_summary.probability(columns[c.metric], c.low, c.high)[
            "probability_missing_as_outside"] for c in config.constraints]
        if obj.sense == "target":
            f = ((value - obj.value) / obj.value) ** 2
            df = 2 * (value - obj.value) / obj.value**2 * grad * chain
        else:
            f, df = value, grad * chain
        if self.scale is None:
            # SLSQP's first step is the gradient itself (its Hessian estimate starts as the
            # identity): scaled so that it moves FIRST_STEP of the box, not to its corners,
            # where members run to the end of the stroke and lose their metrics.
            norm = float(np.linalg.norm(df))
            self.scale = norm / FIRST_STEP if math.isfinite(norm) and norm > 0 else 1.0
        f, df = f / self.scale, df / self.scale
        if not math.isfinite(f):  # no member has a value here: a wall the search backs off
            f, df = UNDEFINED_OBJECTIVE, np.zeros_like(grad)
        out = {
            "design": design, "statistic": value, "statistic_gradient": grad,
            "f": f, "df_dx": df,
            "probabilities": [p for p, _ in probabilities],
            "dp_dx": [dp * chain for _, dp in probabilities],
            "exact_probabilities": exact,
            "columns": columns,
            "without_value": int((~np.isfinite(columns[obj.metric])).sum()),
        }
        self.cache[key] = out
        self.evaluations.append(out)
        return out

    def feasible(self, out: dict) -> bool:
        return self.feasibility(out) >= -FEASIBILITY_TOLERANCE

    def feasibility(self, out: dict) -> float:
        """The worst margin of the smoothed constraints (≥ 0: all met)."""
        margins = [p - c.probability for p, c in zip(out["probabilities"],
                                                     self.config.constraints, strict=True)]
        return min(margins, default=0.0)
