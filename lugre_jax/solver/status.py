"""Per-member outcome codes (an int inside JAX, a string in tables)."""

from __future__ import annotations

import enum

import numpy as np


class Status(enum.IntEnum):
    OK = 0
    END_OF_STROKE = 1
    MAX_STEPS = 2
    NONFINITE = 3
    SOLVER_FAILED = 4
    # No code for non-physical parameters: they are refused before anything is solved
    # (`model.names.physical_problems`, `Params`' checks), so no member could carry it.

    @property
    def label(self) -> str:
        return self.name.lower()


LABELS = np.array([s.label for s in Status])


def labels(codes) -> np.ndarray:
    """Status codes → their strings ('ok', 'end_of_stroke', ...)."""
    return LABELS[np.asarray(codes, dtype=int)]
