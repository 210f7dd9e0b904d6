"""The common members of the uncertain inputs, solved at a design through the sweep
engine's workers."""

from __future__ import annotations

import dataclasses

import numpy as np

from ...execution.session import SessionSpec
from ...solver.columns import add_derived
from ...sweep import sampling
from ...sweep.config import SweepConfig
from .config import RobustConfig


class Sample:
    """Members of the uncertain inputs, solved at any design with the derivatives of the
    study's metrics to the design variables, through a sweep executor kept open."""

    def __init__(self, config: RobustConfig, uncertainty: SweepConfig, executor, workers: int):
        self.config, self.executor, self.workers = config, executor, workers
        self.spec = spec_of(config, uncertainty)
        blocks = list(sampling.blocks(uncertainty))
        self.values = {k: np.concatenate([b[k] for b in blocks]) for k in blocks[0]}
        self.count = len(self.values["member"])
        self.solved = 0

    def solve(self, design: dict[str, float]) -> dict[str, np.ndarray]:
        """Every member's columns at `design` (metrics, `overshoot`, their derivatives, the
        status labels), in member order."""
        from ...sweep.engine import solve_members

        values = {**self.values, **{k: np.full(self.count, v) for k, v in design.items()}}
        columns = solve_members(self.executor, self.spec, values).columns
        self.solved += self.count
        return add_derived(columns, self.config.names)


def spec_of(config: RobustConfig, uncertainty: SweepConfig) -> SessionSpec:
    from ...sweep.engine import session_spec

    spec = session_spec(uncertainty)
    return dataclasses.replace(spec, sensitivity=(config.metrics(), config.names))
