"""The benchmark's members: the four-parameter ranges of `sweeps/four_params.toml`."""

from __future__ import annotations

import numpy as np

T1 = 1.5
RANGES = {
    "m": {"low": 40.0, "high": 120.0},
    "C": {"low": 0.25e-6, "high": 0.45e-6},
    "E": {"low": 3e7, "high": 1e9, "scale": "log"},
    "sigma0": {"low": 1e5, "high": 1e7, "scale": "log"},
}


def sweep_config(n: int, method: str = "sobol", **execution):
    """A sweep over the ranges at the sweep defaults (t1 = T1), as a `SweepConfig`."""
    from ..sweep.config import parse_config

    raw = {"sweep": {"method": method, "n": n, "seed": 0}, "params": RANGES,
           "simulation": {"t1": T1}}  # fmt: skip
    if execution:
        raw["execution"] = execution
    return parse_config(raw)


def four_param_members(n: int, method: str = "sobol") -> dict[str, np.ndarray]:
    """The members of `sweep_config(n, method)`: {name: (n,) array}."""
    from ..sweep.sampling import members

    table = members(sweep_config(n, method))
    return {k: table[k].to_numpy() for k in RANGES}


def median_time(fn, repeats: int, warmup: bool = True) -> tuple[float, object]:
    """Median wall time of `fn()` over `repeats` calls (after one warm-up call), and the
    last result."""
    import time

    out = fn() if warmup else None
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), out


def alternate(fns, rounds: int) -> list[list]:
    """Each of `fns` once per round, in turn, for `rounds` rounds, so that a change of the
    machine's load between rounds weighs on all of them: one list of results per function."""
    out = [[] for _ in fns]
    for _ in range(rounds):
        for fn, done in zip(fns, out, strict=True):
            done.append(fn())
    return out
