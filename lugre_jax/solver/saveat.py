"""Trajectories on a time grid, saved inside the slot loop: the static part (`SaveAt`).

A sweep that asks for trajectories (`[output]`, `sweep/trajectories.py`) gives the loop a
grid of times. Each slot keeps its member's last accepted step (the step's interval, the
end of its run within it and the four states' cubic Hermite coefficients: diffrax's
dense output of a Kvaerno step) and a cursor into the grid; every loop iteration evaluates
that interpolant at the next `per_iteration` grid times of each slot and writes them into
the slot's grid buffer, so the values are those `diffeqsolve(saveat=SaveAt(ts=...))`
gives on the same steps. A step that covers more grid times than that holds its slot for
one more iteration (it does not step meanwhile): `per_iteration` is chosen so that a step
of `dt_max` never does. A member that ends before the end of the grid (the end of the
stroke, its step budget) keeps NaN at the later times: nothing is extrapolated.

At finalize the states on the grid become the saved variables (`metrics.signals`: the
names `simulate --out` writes), with their forward-mode tangents where asked for.

Plain data, free of JAX, as `slots.py`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# What a trajectory can hold, in `simulate --out`'s names and order; t is the grid itself.
VARIABLES = ("t", "x", "v", "a", "z", "p2", "F", "Q")
UNITS = {"t": "s", "x": "m", "v": "m/s", "a": "m/s^2", "z": "m", "p2": "Pa", "F": "N",
         "Q": "m^3/s"}  # fmt: skip
STATES = ("x", "v", "z", "p2")  # what the slots hold on the grid; the rest is derived
# Rows of a slot's pending step: its interval [t0, t1], the end of its run within it (the
# end of the stroke, or t1), then (y0, y1, k0, k1) of each state (`slot_loop._interpolant`).
T0, T1, BOUND = 0, 1, 2
PENDING = 3 + 4 * len(STATES)


@dataclasses.dataclass(frozen=True)
class SaveAt:
    """The static shape of saved trajectories (part of the slot loop's `Layout`).

    - `variables`: the saved variables (of `VARIABLES`, without t), in that order;
    - `n_times`: grid times (the times themselves are an input of the compiled loop);
    - `per_iteration`: grid times evaluated per slot and loop iteration (`per_iteration`);
    - `sensitivities`: whether the variables' derivatives (with respect to the layout's
      `wrt`) are saved too.
    """

    variables: tuple[str, ...]
    n_times: int
    per_iteration: int
    sensitivities: bool = False

    def __post_init__(self):
        unknown = [v for v in self.variables if v not in VARIABLES or v == "t"]
        if unknown or not self.variables:
            raise ValueError(f"saved variables must be some of {VARIABLES[1:]}, "
                             f"got {self.variables}")  # fmt: skip
        if self.n_times < 1 or not 1 <= self.per_iteration <= self.n_times:
            raise ValueError(f"a grid of {self.n_times} times, {self.per_iteration} a step")


def per_iteration(times: np.ndarray, dt_max: float) -> int:
    """The most grid times a step of at most `dt_max` covers (its two ends included),
    rounded up to a multiple of 4 (XLA's vector width), at most the grid's size."""
    times = np.asarray(times, dtype=np.float64)
    reach = np.searchsorted(times, times + dt_max, side="right") - np.arange(len(times))
    most = int(reach.max()) + 1
    return int(min(len(times), -(-most // 4) * 4))


def bytes_per_member(saveat: SaveAt, wrt: int) -> int:
    """Bytes of one finished member's saved trajectory (and tangents) in a loop's output."""
    copies = 1 + (wrt if saveat.sensitivities else 0)
    return 8 * len(saveat.variables) * saveat.n_times * copies
