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


# A sweep whose heavy, open-throttle corner reaches the end of a short stroke (stop_fraction
# 0.3, a soft oil: E = 3e7), most of its members after settling, some before; t_gate0 is
# missed by the slowest ok members. Sensitivities of three metrics to the varied m, C, Fs
# and to sigma2, only differentiated. B differs from A in one base parameter, m0.
CORNER_SWEEP = """
[sweep]
method = "sobol"
n = 32
seed = 0
[params.m]
low = 40.0
high = 120.0
[params.C]
low = 0.3e-6
high = 1.6e-6
[params.Fs]
low = 150.0
high = 250.0
[base]
E = 3e7
m0 = {m0}
[simulation]
t1 = 1.0
stop_fraction = 0.3
gates = [[0.02, 0.05]]
[execution]
workers = 0
[sensitivity]
metrics = ["v_plateau", "v_peak", "t_gate0"]
wrt = ["m", "C", "Fs", "sigma2"]
"""


@pytest.fixture(scope="session")
def corner_sweeps(tmp_path_factory):
    """(A, B): the `CORNER_SWEEP` with m0 = 3 (Table 1's) and m0 = 13, solved in this
    process with the sweep's figure; one compiled solve serves both."""
    from lugre_jax.execution.executors import InProcess
    from lugre_jax.sweep import load_config, run_sweep

    root = tmp_path_factory.mktemp("corner")
    results = []
    for name, m0 in (("a", 3.0), ("b", 13.0)):
        path = root / f"{name}.toml"
        path.write_text(CORNER_SWEEP.format(m0=m0))
        results.append(run_sweep(load_config(path), root / name, executor=InProcess(),
                                 progress=False))  # fmt: skip
    return tuple(results)
