"""SUNDIALS CVODES through CasADi on the project's equations: a peer solver for benchmarks.

The vector field is written again here in CasADi symbolics (not imported from `lugre_jax`), so
that the peer is an independent implementation of the same equations:

    speed = sqrt(v² + v_reg²)
    gS    = Fc + (Fs − Fc)·exp(−(speed/vs)^n)
    dz/dt = v − σ0·speed·z/gS
    F     = σ0·z + σ1·dz/dt + σ2·v
    dv/dt = g − (F + p2·A2)/(m0 + m)
    Q     = C·p2/(p2² + p_reg²)^(1/4)
    dp2/dt = E/(V0 − A2·x)·(A2·v − Q)
    dx/dt = v

with y = (x, v, z, p2) = 0 at t = 0. CVODES runs BDF with Newton iterations and the exact
Jacobian from CasADi's algorithmic differentiation. Every parameter is a CasADi parameter (the
`p` input of the integrator), so one integrator object, built once per (t1, rtol, atol) and
cached, serves every member.

Tolerances: `rtol` relative and `atol·scale` absolute per state with
scale = (0.1, 0.1, Fs/σ0, (m0+m)·g/A2). CVODES through CasADi takes only a scalar `abstol`, so
the integrator runs on the scaled state s = y/scale instead; since the scale is constant in time
that is the same ODE, and a scalar abstol on s is exactly `atol·scale` on y (rtol is
scale-invariant).

Importing this module imports neither JAX nor scipy.stats (the defaults are read from
`lugre_jax.model.params`, and the sampler built, only when needed), which keeps the start-up of
spawned worker processes short.
"""

from __future__ import annotations

import functools
import multiprocessing
import multiprocessing.pool
import os
import time
from collections.abc import Mapping

import casadi as ca
import numpy as np

# The parameter contract, in the order of the integrator's `p` vector.
NAMES: tuple[str, ...] = (
    "m", "m0", "C", "E", "sigma0", "sigma1", "sigma2",
    "Fs", "Fc", "vs", "n", "A2", "V0", "g", "v_reg", "p_reg",
)  # fmt: skip

# Four-parameter ranges of the project's sweeps: (name, low, high, log-uniform?).
FOUR_PARAM_RANGES: tuple[tuple[str, float, float, bool], ...] = (
    ("m", 40.0, 120.0, False),
    ("C", 0.25e-6, 0.45e-6, False),
    ("E", 3e7, 1e9, True),
    ("sigma0", 1e5, 1e7, True),
)

MAX_NUM_STEPS = 100_000


@functools.cache
def default_params() -> dict[str, float]:
    """Table 1 of the paper, from `lugre_jax.model.params.Params` (imported here, not at
    module level, because it pulls in JAX)."""
    from lugre_jax.model.params import Params

    defaults = {name: float(value) for name, value in Params().as_dict().items()}
    missing = set(NAMES) - set(defaults)
    if missing:
        raise RuntimeError(f"lugre_jax.model.params.Params lacks parameters {sorted(missing)}")
    return {name: defaults[name] for name in NAMES}


def _state_scale(m, m0, Fs, sigma0, g, A2):
    """Typical magnitudes of (x, v, z, p2); works on CasADi symbols and NumPy arrays alike."""
    return (0.1, 0.1, Fs / sigma0, (m0 + m) * g / A2)


def _vector_field() -> tuple[ca.SX, ca.SX, ca.SX]:
    """The scaled state s, the parameter vector and ds/dt, all CasADi SX."""
    par = {name: ca.SX.sym(name) for name in NAMES}
    m, m0, C, E = par["m"], par["m0"], par["C"], par["E"]
    sigma0, sigma1, sigma2 = par["sigma0"], par["sigma1"], par["sigma2"]
    Fs, Fc, vs, n = par["Fs"], par["Fc"], par["vs"], par["n"]
    A2, V0, g, v_reg, p_reg = par["A2"], par["V0"], par["g"], par["v_reg"], par["p_reg"]

    s = ca.SX.sym("s", 4)
    scale = ca.vertcat(*_state_scale(m, m0, Fs, sigma0, g, A2))
    y = s * scale
    x, v, z, p2 = y[0], y[1], y[2], y[3]

    speed = ca.sqrt(v**2 + v_reg**2)
    # (speed/vs)^n written through exp/log: speed > 0 thanks to v_reg, and CasADi's power
    # with a symbolic exponent would differentiate through log anyway.
    g_stribeck = Fc + (Fs - Fc) * ca.exp(-ca.exp(n * ca.log(speed / vs)))
    dz = v - sigma0 * speed * z / g_stribeck
    friction = sigma0 * z + sigma1 * dz + sigma2 * v
    dv = g - (friction + p2 * A2) / (m0 + m)
    flow = C * p2 / (p2**2 + p_reg**2) ** 0.25
    dp2 = E / (V0 - A2 * x) * (A2 * v - flow)

    ds = ca.vertcat(v, dv, dz, dp2) / scale
    return s, ca.vertcat(*(par[name] for name in NAMES)), ds


@functools.cache
def build_integrator(t1: float, rtol: float, atol: float) -> ca.Function:
    """The CVODES integrator from t = 0 to `t1` (one output time), cached per settings.

    Inputs `x0` (scaled initial state) and `p` (parameters in the order of `NAMES`); output
    `xf` is the scaled state at `t1`.
    """
    s, p, ds = _vector_field()
    opts = {
        "reltol": float(rtol),
        "abstol": float(atol),  # on the scaled state: atol·scale on the physical one
        "max_num_steps": MAX_NUM_STEPS,
        # The defaults, stated: BDF with Newton and a direct linear solver on the exact
        # AD Jacobian. CasADi only accepts these spellings in lower case.
        "linear_multistep_method": "bdf",
        "nonlinear_solver_iteration": "newton",
        "newton_scheme": "direct",
    }
    return ca.integrator("F", "cvodes", {"x": s, "p": p, "ode": ds}, 0.0, [float(t1)], opts)


def _parameter_matrix(members: Mapping[str, np.ndarray]) -> np.ndarray:
    """Members as an (N, len(NAMES)) float array, defaults filling the unspecified columns.

    Raises `ValueError` for an unknown name, a non-1-D array or arrays of unequal length.
    """
    unknown = sorted(set(members) - set(NAMES))
    if unknown:
        raise ValueError(f"unknown parameters {unknown}; known: {', '.join(NAMES)}")
    columns = {name: np.asarray(values, dtype=float) for name, values in members.items()}
    if not columns:
        raise ValueError("members must name at least one parameter (to give their number N)")
    lengths = {name: col.shape for name, col in columns.items()}
    if any(len(shape) != 1 for shape in lengths.values()) or len(set(lengths.values())) != 1:
        raise ValueError(f"member arrays must be 1-D and of equal length, got shapes {lengths}")
    (n_members,) = next(iter(lengths.values()))
    defaults = default_params()
    matrix = np.empty((n_members, len(NAMES)))
    for j, name in enumerate(NAMES):
        matrix[:, j] = columns.get(name, defaults[name])
    return matrix


def _solve_matrix(matrix: np.ndarray, t1: float, rtol: float, atol: float) -> dict[str, np.ndarray]:
    """Solve each row of a parameter matrix in turn with the cached integrator."""
    integrator = build_integrator(t1, rtol, atol)
    n_members = matrix.shape[0]
    final = np.full((n_members, 4), np.nan)
    ok = np.zeros(n_members, dtype=bool)
    num_steps = np.full(n_members, -1, dtype=np.int64)
    x0 = np.zeros(4)
    for i in range(n_members):
        try:
            scaled = integrator(x0=x0, p=matrix[i])["xf"]
        except RuntimeError:
            # CVODES errors (too much work, convergence failures) come back as RuntimeError;
            # the member keeps ok = False and NaN values.
            continue
        values = dict(zip(NAMES, matrix[i], strict=True))
        scale = _state_scale(*(values[k] for k in ("m", "m0", "Fs", "sigma0", "g", "A2")))
        final[i] = np.asarray(scaled).ravel() * np.asarray(scale)
        ok[i] = bool(np.all(np.isfinite(final[i])))
        num_steps[i] = int(integrator.stats()["nsteps"])
    return {
        "x_end": final[:, 0],
        "v_end": final[:, 1],
        "p2_end": final[:, 3],
        "ok": ok,
        "num_steps": num_steps,
    }


def solve_members(
    members: Mapping[str, np.ndarray], t1: float = 1.5, rtol: float = 1e-7, atol: float = 1e-7
) -> dict[str, np.ndarray]:
    """Integrate every member from y = 0 to `t1` with CVODES, one after another.

    **Arguments:** `members` maps parameter names to 1-D arrays of one length N (other
    parameters take the Table 1 values); `rtol` is relative, `atol` absolute on the scaled
    states (see the module docstring).

    **Returns:** length-N arrays `v_end` (m/s), `x_end` (m) and `p2_end` (Pa) at `t1`; `ok`
    (False, with NaN values, where CVODES failed); `num_steps` (CVODES steps, -1 on failure).

    **Raises:** `ValueError` for malformed `members`, before any work.
    """
    return _solve_matrix(_parameter_matrix(members), t1, rtol, atol)


def worker_pool(processes: int = 2) -> multiprocessing.pool.Pool:
    """A pool of `processes` spawned workers, returned once every one has started.

    Pass it to `solve_members_parallel(..., pool=...)` to keep process start-up out of timings;
    close it with `pool.terminate()` or use it as a context manager.
    """
    pool = multiprocessing.get_context("spawn").Pool(processes)
    # Each task waits briefly so the tasks spread over the workers; repeat until every worker
    # has answered, i.e. has imported this module and CasADi.
    seen: set[int] = set()
    while len(seen) < processes:
        seen.update(pool.map(_pid_after, [0.05] * processes, chunksize=1))
    return pool


def _pid_after(seconds: float) -> int:
    """The worker's process id, after a pause."""
    time.sleep(seconds)
    return os.getpid()


def solve_members_parallel(
    members: Mapping[str, np.ndarray],
    t1: float = 1.5,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    processes: int = 2,
    pool: multiprocessing.pool.Pool | None = None,
) -> dict[str, np.ndarray]:
    """`solve_members`, with the members split into `processes` contiguous parts solved in
    worker processes; results are in the order of `members`.

    Each worker builds its integrator once per (t1, rtol, atol) and keeps it. Without `pool`, a
    spawned pool is started and closed inside the call (its start-up is part of the cost); pass
    one from `worker_pool` to reuse warm workers.
    """
    matrix = _parameter_matrix(members)
    parts = [part for part in np.array_split(matrix, processes) if part.shape[0]]
    if not parts:
        return _solve_matrix(matrix, t1, rtol, atol)
    tasks = [(part, t1, rtol, atol) for part in parts]
    if pool is None:
        with multiprocessing.get_context("spawn").Pool(processes) as own_pool:
            results = own_pool.starmap(_solve_matrix, tasks, chunksize=1)
    else:
        results = pool.starmap(_solve_matrix, tasks, chunksize=1)
    return {key: np.concatenate([r[key] for r in results]) for key in results[0]}


def four_param_members(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    """`n` scrambled Sobol points over the four-parameter ranges (m, C linear; E, σ0 log-uniform).

    The points are the first `n` of `scipy.stats.qmc.Sobol(d=4, seed=seed)`, columns in the
    order m, C, E, sigma0.
    """
    from scipy.stats import qmc  # here: scipy.stats takes ~1 s to import in every worker

    sampler = qmc.Sobol(d=len(FOUR_PARAM_RANGES), scramble=True, seed=seed)
    # random_base2 gives the same leading points as random(n) without the warning that n is
    # not a power of two.
    unit = sampler.random_base2(max(0, int(np.ceil(np.log2(max(n, 1))))))[:n]
    members = {}
    for j, (name, low, high, log) in enumerate(FOUR_PARAM_RANGES):
        if log:
            members[name] = np.exp(np.log(low) + unit[:, j] * (np.log(high) - np.log(low)))
        else:
            members[name] = low + unit[:, j] * (high - low)
    return members
