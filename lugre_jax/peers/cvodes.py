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

There is no end-of-stroke event: a member that reaches x = V0/A2 (the rod chamber empty)
before t1 comes back finite, with `ok` True, and meaningless; check `x_end`.

Sensitivities (`solve_members_sensitivity` and its `_parallel` variant): dv(t1)/dθ by CasADi's
forward-mode AD through the integrator, i.e. CVODES integrating the forward sensitivity
equations with the state, the sensitivities taking part in the error control (along steps
|θ|, see `build_sensitivity`). The reverse mode that CasADi picks by default for a Jacobian of
one output fails on these members (too much work in the backward problem), hence
`ad_weight = 0`. The derivative function is built once per (t1, rtol, atol, wrt) and cached.
Only v (and x) are read: their scale is the constant 0.1, so the scaling adds no θ-dependence.

Neither JAX nor scipy.stats is imported by this module or the functions that solve (defaults
come from the plain data of `lugre_jax.model.names`; the sampler is built only when asked
for), which keeps the start-up of spawned worker processes short.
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

from ..errors import InputError

# The parameter contract, in the order of the integrator's `p` vector.
NAMES: tuple[str, ...] = (
    "m", "m0", "C", "E", "sigma0", "sigma1", "sigma2",
    "Fs", "Fc", "vs", "n", "A2", "V0", "g", "v_reg", "p_reg",
)  # fmt: skip

MAX_NUM_STEPS = 100_000


@functools.cache
def default_params() -> dict[str, float]:
    """Table 1 of the paper and the regularization constants, from `lugre_jax.model.names`
    (plain data: importing it imports no JAX)."""
    from lugre_jax.model.names import DEFAULTS

    defaults = {name: float(value) for name, value in DEFAULTS.items()}
    missing = set(NAMES) - set(defaults)
    if missing:
        raise RuntimeError(f"lugre_jax.model.names.DEFAULTS lacks parameters {sorted(missing)}")
    return {name: defaults[name] for name in NAMES}


# The parameters `_state_scale` takes, in its order.
SCALE_ARGS: tuple[str, ...] = ("m", "m0", "Fs", "sigma0", "g", "A2")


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

    Raises `InputError` for an unknown name, a non-1-D array or arrays of unequal length.
    """
    unknown = sorted(set(members) - set(NAMES))
    if unknown:
        raise InputError(f"unknown parameters {unknown}; known: {', '.join(NAMES)}")
    columns = {name: np.asarray(values, dtype=float) for name, values in members.items()}
    if not columns:
        raise InputError("members must name at least one parameter (to give their number N)")
    lengths = {name: col.shape for name, col in columns.items()}
    if any(len(shape) != 1 for shape in lengths.values()) or len(set(lengths.values())) != 1:
        raise InputError(f"member arrays must be 1-D and of equal length, got shapes {lengths}")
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
        scale = _state_scale(*(values[k] for k in SCALE_ARGS))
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

    **Raises:** `InputError` for malformed `members`, before any work.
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
    parts_per_process: int = 1,
) -> dict[str, np.ndarray]:
    """`solve_members`, with the members split into `processes · parts_per_process`
    contiguous parts solved in worker processes; results are in the order of `members`.

    Each worker builds its integrator once per (t1, rtol, atol) and keeps it. Without `pool`, a
    spawned pool is started and closed inside the call (its start-up is part of the cost); pass
    one from `worker_pool` to reuse warm workers. More than one part per process lets a worker
    that finishes early take the next part, so the workers finish closer together.
    """
    matrix = _parameter_matrix(members)
    return _solve_in_parts(
        _solve_matrix, matrix, (t1, rtol, atol), processes, pool, parts_per_process
    )


def _solve_in_parts(solve, matrix, args, processes, pool, parts_per_process) -> dict:
    """`solve(part, *args)` on contiguous parts of `matrix` in worker processes, the results
    concatenated in order."""
    parts = [p for p in np.array_split(matrix, processes * parts_per_process) if p.shape[0]]
    if not parts:
        return solve(matrix, *args)
    tasks = [(part, *args) for part in parts]
    if pool is None:
        with multiprocessing.get_context("spawn").Pool(processes) as own_pool:
            results = own_pool.starmap(solve, tasks, chunksize=1)
    else:
        results = pool.starmap(solve, tasks, chunksize=1)
    return {key: np.concatenate([r[key] for r in results]) for key in results[0]}


@functools.cache
def build_sensitivity(t1: float, rtol: float, atol: float, wrt: tuple[str, ...]) -> ca.Function:
    """v(t1) and its forward-mode derivatives along the parameters `wrt`, cached per settings.

    Inputs `u` (zeros), `w` (one step per `wrt` name) and `p` (parameters in the order of
    `NAMES`); outputs `v` (m/s) and `x` (m) at t1 and `jac_v_u` (1 × len(wrt)): dv/du of
    v(θ + u·w) at u = 0, i.e. w·dv/dθ.

    Steps w = |θ| rather than unit ones make every sensitivity about as large as v (in
    physical units dv/dC is about 1e5, dv/dm about 3e-4), so the scalar abstol, which CVODES
    applies to the sensitivities too, means the same for each of them. Measured against unit
    steps at rtol = atol = 1e-7: 25-45 % fewer steps, 1.7× less time, the elasticities still
    within 2e-5 of converged ones.
    """
    unknown = sorted(set(wrt) - set(NAMES))
    if unknown or not wrt:
        raise InputError(f"wrt must name parameters among {', '.join(NAMES)}, got {wrt}")
    integrator = build_integrator(t1, rtol, atol)
    p = ca.MX.sym("p", len(NAMES))
    w = ca.MX.sym("w", len(wrt))
    u = ca.MX.sym("u", len(wrt))
    shifted = [p[j] for j in range(len(NAMES))]
    for k, name in enumerate(wrt):
        shifted[NAMES.index(name)] += u[k] * w[k]
    theta = ca.vertcat(*shifted)
    scaled_end = integrator(x0=ca.DM.zeros(4), p=theta)["xf"]
    # Physical values from the scaled state, with the scale as a function of θ so that AD
    # would carry a θ-dependent scale. The x and v scales are the constant 0.1, hence
    # dv/dθ = 0.1·ds_v/dθ.
    scale = _state_scale(*(theta[NAMES.index(name)] for name in SCALE_ARGS))
    assert isinstance(scale[1], float), "the v scale must not depend on the parameters"
    v_end, x_end = scaled_end[1] * scale[1], scaled_end[0] * scale[0]
    # ad_weight = 0: forward mode (CVODES's forward sensitivities); the reverse mode that
    # CasADi picks for one output by default fails on these members.
    v_of_u = ca.Function(
        "v_end", [u, w, p], [v_end, x_end], ["u", "w", "p"], ["v", "x"], {"ad_weight": 0}
    )
    return v_of_u.factory("v_end_sensitivity", ["u", "w", "p"], ["v", "x", "jac:v:u"])


def _sensitivity_steps(function: ca.Function, nominal: str) -> int:
    """Steps of the last solve with sensitivities inside `function`, or -1 if none is found.

    The CVODES instance that integrates the sensitivities is nested inside the derivative
    function and called with its own memory, whose statistics are read here.
    """
    stack = [function]
    while stack:
        current = stack.pop()
        for name in current.get_function():
            inner = current.get_function(name)
            if inner.class_name() != "CvodesInterface":
                stack.append(inner)
            elif name != nominal:
                for mem in range(4):  # the first used one: 1 when called from a Function
                    try:
                        return int(inner.stats(mem)["nsteps"])
                    except RuntimeError:  # this memory object has not been used
                        continue
    return -1


def _solve_matrix_sensitivity(
    matrix: np.ndarray, t1: float, rtol: float, atol: float, wrt: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """v(t1) and dv(t1)/dθ for each row of a parameter matrix, in turn."""
    function = build_sensitivity(t1, rtol, atol, wrt)
    nominal = build_integrator(t1, rtol, atol).name()
    columns = [NAMES.index(name) for name in wrt]
    n_members = matrix.shape[0]
    v_end = np.full(n_members, np.nan)
    x_end = np.full(n_members, np.nan)
    d_v_end = np.full((n_members, len(wrt)), np.nan)
    ok = np.zeros(n_members, dtype=bool)
    num_steps = np.full(n_members, -1, dtype=np.int64)
    u = np.zeros(len(wrt))
    for i in range(n_members):
        theta = matrix[i, columns]
        step = np.where(theta != 0.0, np.abs(theta), 1.0)
        try:
            out = function(u=u, w=step, p=matrix[i])
        except RuntimeError:  # as in `_solve_matrix`: ok = False, NaN values
            continue
        v_end[i] = float(out["v"])
        x_end[i] = float(out["x"])
        d_v_end[i] = np.asarray(out["jac_v_u"]).ravel() / step
        ok[i] = bool(np.isfinite(v_end[i]) and np.all(np.isfinite(d_v_end[i])))
        num_steps[i] = _sensitivity_steps(function, nominal)
    return {"v_end": v_end, "x_end": x_end, "d_v_end": d_v_end, "ok": ok, "num_steps": num_steps}


def solve_members_sensitivity(
    members: Mapping[str, np.ndarray],
    wrt: tuple[str, ...] | list[str],
    t1: float = 1.5,
    rtol: float = 1e-7,
    atol: float = 1e-7,
) -> dict[str, np.ndarray]:
    """`solve_members` with the derivatives of v(t1) to the parameters `wrt`, by CVODES's
    forward sensitivities (see the module docstring), one member after another.

    **Returns:** length-N `v_end` (m/s), `x_end` (m), `ok`, `num_steps` (steps of the solve
    with sensitivities, -1 on failure or where CasADi gives no statistics) and `d_v_end`,
    shape (N, len(wrt)): dv(t1)/dθ in physical units, column k for `wrt[k]`.

    **Raises:** `InputError` for malformed `members` or an unknown name in `wrt`.
    """
    wrt = tuple(wrt)
    build_sensitivity(t1, rtol, atol, wrt)  # checks wrt before any work
    return _solve_matrix_sensitivity(_parameter_matrix(members), t1, rtol, atol, wrt)


def solve_members_sensitivity_parallel(
    members: Mapping[str, np.ndarray],
    wrt: tuple[str, ...] | list[str],
    t1: float = 1.5,
    rtol: float = 1e-7,
    atol: float = 1e-7,
    processes: int = 2,
    pool: multiprocessing.pool.Pool | None = None,
    parts_per_process: int = 1,
) -> dict[str, np.ndarray]:
    """`solve_members_sensitivity` in worker processes, split as in `solve_members_parallel`."""
    wrt = tuple(wrt)
    build_sensitivity(t1, rtol, atol, wrt)  # checks wrt here, not in a worker
    matrix = _parameter_matrix(members)
    return _solve_in_parts(
        _solve_matrix_sensitivity, matrix, (t1, rtol, atol, wrt), processes, pool,
        parts_per_process,
    )  # fmt: skip
