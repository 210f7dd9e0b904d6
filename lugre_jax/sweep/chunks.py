"""Members → chunks: fixed-size groups of members solved by one compiled, vmapped call.

`vmap` runs every member of a chunk until its slowest member ends, so chunks should hold
members of similar cost. The cost is predicted from the physics of the transient (below);
measured on the four-parameter ranges it ranks members' step counts with a Spearman
correlation of 0.87 and cuts the batch cost from 2.8× to 1.5× the sum of the members' own
steps at 256 members per chunk (`benchmarks/`).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd

from ..model.params import Params


@dataclasses.dataclass(frozen=True)
class Chunk:
    """One unit of work: which members, with which values of the varied parameters."""

    name: str  # file stem of its results, e.g. "chunk-00003" or "retry-00000"
    members: np.ndarray  # member ids, int64
    values: dict[str, np.ndarray]  # varied parameter → values, aligned with `members`


def predicted_cost(table: pd.DataFrame, base: Params) -> np.ndarray:
    """A number that grows with a member's solver steps (for ordering only).

    The transient is ringing of the hydraulic mode, ω = sqrt(E·A2²/(V0·M)), damped by the
    throttle and viscous friction at the rate α = (E·C/(2·V0·sqrt(p2)) + σ2/M)/2 with p2 the
    pressure that holds the load: the number of periods to decay is ~ ω/α.
    """

    def col(name):
        return table[name].to_numpy() if name in table else float(getattr(base, name))

    mass = col("m0") + col("m")
    p2 = mass * col("g") / col("A2")
    omega = np.sqrt(col("E") * col("A2") ** 2 / (col("V0") * mass))
    alpha = 0.5 * (col("E") * col("C") / (2 * col("V0") * np.sqrt(p2)) + col("sigma2") / mass)
    return np.broadcast_to(omega / alpha, (len(table),))


def plan(
    table: pd.DataFrame, base: Params, chunk_size: int, *, order: str, prefix: str = "chunk"
) -> list[Chunk]:
    """Split members into chunks of at most `chunk_size`, grouped by predicted cost.

    Deterministic: the same members and settings always give the same chunks (which
    `--resume` relies on).
    """
    ids = table["member"].to_numpy()
    if order == "cost":
        ordering = np.argsort(predicted_cost(table, base), kind="stable")
    else:
        ordering = np.arange(len(table))
    names = [c for c in table.columns if c != "member"]
    chunks = []
    for k, start in enumerate(range(0, len(ordering), chunk_size)):
        rows = ordering[start : start + chunk_size]
        chunks.append(
            Chunk(
                name=f"{prefix}-{k:05d}",
                members=ids[rows],
                values={name: table[name].to_numpy()[rows] for name in names},
            )
        )
    return chunks
