"""Members → segments: the order in which the workers get them.

A slot loop holds each member in its own slot, so members need not be grouped by cost;
but the members that remain when the queue runs out decide how long the last slots run
while the others idle, so the queue is ordered by predicted cost, most expensive first
(within each block of `sampling.BLOCK` members: a sweep of any size stays in bounded
memory). The chunked path (`batching = "chunks"`) cuts the same order into chunks of
members of similar cost; for Dask, whose tasks each drain their slots, the order is dealt
into segments of equal predicted cost instead. The order is deterministic, which
`--resume` relies on.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from ..execution.executors import Segment


def predicted_cost(values: dict[str, np.ndarray], base: dict[str, float], count: int) -> np.ndarray:
    """A number that grows with a member's solver steps (for ordering only).

    The transient is ringing of the hydraulic mode, ω = sqrt(E·A2²/(V0·M)), damped by the
    throttle and viscous friction at the rate α = (E·C/(2·V0·sqrt(p2)) + σ2/M)/2 with p2 the
    pressure that holds the load: the number of periods to decay is ~ ω/α. On the
    four-parameter ranges it ranks the members' step counts with a Spearman correlation
    of 0.87-0.98 (`benchmarks/`).
    """

    def col(name):
        return values[name] if name in values else base[name]

    mass = col("m0") + col("m")
    p2 = mass * col("g") / col("A2")
    omega = np.sqrt(col("E") * col("A2") ** 2 / (col("V0") * mass))
    alpha = 0.5 * (col("E") * col("C") / (2 * col("V0") * np.sqrt(p2)) + col("sigma2") / mass)
    return np.broadcast_to(omega / alpha, (count,))


SMALLEST = 64  # members: below this a call costs more than it balances


def segments(
    blocks: Iterable[dict[str, np.ndarray]],
    base: dict[str, float],
    size: int,
    *,
    order: str = "cost",
    skip: np.ndarray | None = None,
    total: int | None = None,
    holders: int = 1,
    smallest: int = SMALLEST,
    parts: int | None = None,
) -> Iterator[Segment]:
    """Segments of at most `size` members, most expensive first within each block (or,
    with `parts`, within each segment); members with `skip[member]` set (solved already)
    are left out.

    Given the number of members to hand out (`total`), the segments shrink as the queue
    runs out (guided self-scheduling: half of what is left per holder, at least
    `smallest`), so that the workers run out of members at about the same time.
    `holders`: how many segments the executor holds at once (its workers, times the
    segments each holds: `executors.IN_FLIGHT`); counting only the workers, the first
    worker would hold its first two segments, the most expensive quarter of a sweep each.

    `parts` (with `total`), instead: segments of equal size (at most `size`), as many as a
    multiple of `parts`, and of equal predicted cost: a block's members, in cost order, are
    dealt to its segments in turn, so that each segment is in cost order too. For
    executors whose every segment is a task run to its end, its slots drained (Dask):
    there, shrinking segments would each pay the drain; a last round that is not a
    multiple of the threads leaves some of them idle; and segments cut one after another
    from the cost order differ in cost (the first holds the costliest members, and its
    worker is still on it when the others are done).
    """
    remaining = total
    if parts is not None and total:
        left = parts * -(-total // (parts * size))  # segments still to cut
    for block in blocks:
        member = block["member"]
        values = {k: v for k, v in block.items() if k != "member"}
        keep = np.ones(len(member), bool) if skip is None else ~skip[member]
        rows = np.flatnonzero(keep)
        if order == "cost":
            cost = predicted_cost({k: v[rows] for k, v in values.items()}, base, len(rows))
            rows = rows[np.argsort(-cost, kind="stable")]
        if parts is not None and total:
            cuts = start = 0  # this block's segments, sized as if cut one after another
            while start < len(rows):
                step = max(1, min(-(-remaining // left), len(rows) - start))
                left, remaining = max(1, left - 1), remaining - step
                start, cuts = start + step, cuts + 1
            for first in range(cuts):  # dealt in turn
                take = rows[first::cuts]
                yield Segment(member[take], {k: v[take] for k, v in values.items()})
            continue
        start = 0
        while start < len(rows):
            step = size
            if remaining is not None:
                step = min(size, max(smallest, -(-remaining // (2 * holders))))
                remaining -= min(step, len(rows) - start)
            take = rows[start : start + step]
            start += step
            yield Segment(member[take], {k: v[take] for k, v in values.items()})
