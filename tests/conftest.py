"""Test set-up: float64 and the persistent compilation cache, once per session."""

from lugre_jax import runtime

runtime.configure()

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from lugre_jax import Params, SolverSettings  # noqa: E402
from lugre_jax.solver.batch import run_batch, stack  # noqa: E402

# A spread of members over every parameter that moves the plateau, within ranges where the
# transient has died out well before t1 = 2 s (low E and heavy loads settle slowest).
SPREAD_RANGES = {
    "m": (40.0, 120.0),
    "C": (0.25e-6, 0.45e-6),
    "E": (3e7, 1e9),
    "sigma0": (1e5, 1e7),
    "sigma1": (0.0, 1.0),
    "sigma2": (10.0, 60.0),
    "Fs": (150.0, 250.0),
    "Fc": (30.0, 80.0),
    "vs": (0.005, 0.05),
    "n": (0.05, 2.0),
}
LOG_SCALE = {"E", "sigma0", "vs", "n"}


def spread_members(count: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    out = {}
    for name, (low, high) in SPREAD_RANGES.items():
        u = rng.random(count)
        if name in LOG_SCALE:
            out[name] = np.exp(np.log(low) + u * (np.log(high) - np.log(low)))
        else:
            out[name] = low + u * (high - low)
    return out


@pytest.fixture(scope="session")
def default_settings() -> SolverSettings:
    return SolverSettings(t1=2.0)


@pytest.fixture(scope="session")
def spread_batch(default_settings):
    """24 members spread over all parameters, solved once at default settings."""
    members = spread_members(24, seed=1)
    params = stack(members)
    metrics = {k: np.asarray(v) for k, v in run_batch(params, default_settings).items()}
    return members, params, metrics


@pytest.fixture(scope="session")
def table1() -> Params:
    return Params()


def bisect_plateau(m, C, Fc=None):
    """The exact plateau of each member by bisection of the steady force balance
    (m0 + m)·g = g(v) + σ2·v + A2·(A2·v/C)², in NumPy (no code of the project's solver or
    steady state), Table 1 elsewhere: an independent oracle for sweeps of m, C and Fc."""
    from lugre_jax.model.names import DEFAULTS as p

    m = np.asarray(m, dtype=float)
    Fc = p["Fc"] if Fc is None else np.asarray(Fc, dtype=float)
    drive = (p["m0"] + m) * p["g"]
    low, high = np.zeros_like(m), C / p["A2"] * np.sqrt(drive / p["A2"])
    for _ in range(200):
        v = 0.5 * (low + high)
        r = (drive - Fc - (p["Fs"] - Fc) * np.exp(-((v / p["vs"]) ** p["n"]))
             - p["sigma2"] * v - p["A2"] * (p["A2"] * v / C) ** 2)  # fmt: skip
        low, high = np.where(r > 0, v, low), np.where(r > 0, high, v)
    return 0.5 * (low + high)


@pytest.fixture(scope="session")
def plateau_oracle():
    return bisect_plateau
