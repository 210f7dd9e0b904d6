"""An independent NumPy/SciPy implementation of the same regularized equations.

Written separately from `cylinder.py` (plain NumPy floats, physical states, SciPy's
`solve_ivp`) so that tests and benchmarks can compare the JAX solver against it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from .params import Params


def _values(params: Params) -> dict[str, float]:
    return {k: float(v) for k, v in params.as_dict().items()}


def make_rhs(params: Params):
    """f(t, y) for physical y = (x, v, z, p2), as plain Python arithmetic."""
    P = _values(params)
    mass = P["m0"] + P["m"]
    drive = P["g"]

    def opening(t):  # the C¹ smoothstep of `cylinder.valve_opening`, written again
        if P["t_open"] <= 0:
            return 1.0
        s = min(max(t / P["t_open"], 0.0), 1.0)
        return s * s * (3.0 - 2.0 * s)

    def rhs(t, y):
        x, v, z, p2 = y
        speed = math.sqrt(v * v + P["v_reg"] ** 2)
        g_v = P["Fc"] + (P["Fs"] - P["Fc"]) * math.exp(-((speed / P["vs"]) ** P["n"]))
        dz = v - P["sigma0"] * speed * z / g_v
        force = P["sigma0"] * z + P["sigma1"] * dz + P["sigma2"] * v
        dv = drive - (force + p2 * P["A2"]) / mass
        q = P["C"] * opening(t) * p2 / (p2 * p2 + P["p_reg"] ** 2) ** 0.25
        dp2 = P["E"] / (P["V0"] - P["A2"] * x) * (P["A2"] * v - q)
        return np.array([v, dv, dz, dp2])

    return rhs


def scales(params: Params) -> np.ndarray:
    P = _values(params)
    return np.array([0.1, 0.1, P["Fs"] / P["sigma0"], (P["m0"] + P["m"]) * P["g"] / P["A2"]])


def solve_reference(
    params: Params,
    t1: float,
    *,
    method: str = "Radau",
    rtol: float = 1e-10,
    atol: float = 1e-10,
    t_eval: np.ndarray | None = None,
    dense_output: bool = False,
):
    """`solve_ivp` on the physical states; `atol` is per scaled state, like the JAX solver."""
    return solve_ivp(
        make_rhs(params),
        (0.0, t1),
        np.zeros(4),
        method=method,
        rtol=rtol,
        atol=atol * scales(params),
        t_eval=t_eval,
        dense_output=dense_output,
    )


def jacobian(params: Params, y, t: float = 0.0, step: float = 1e-3) -> np.ndarray:
    """d(dv/dt, dz/dt, dp2/dt)/d(v, z, p2) (3 × 3) of the twin at physical y = (x, v, z, p2),
    by fourth-order central differences: steps of `step` times each state's scale (and
    of v itself, so a slow plateau keeps its sign), truncation ~step⁴, rounding ~ε/step."""
    rhs, y = make_rhs(params), np.asarray(y, dtype=float)
    columns = []
    for i, scale in zip((1, 2, 3), scales(params)[1:], strict=True):
        h = step * min(scale, abs(y[i])) if y[i] else step * scale
        point = lambda k: rhs(t, y + k * h * np.eye(4)[i])[1:]  # noqa: E731, B023
        columns.append((8 * (point(1) - point(-1)) - (point(2) - point(-2))) / (12 * h))
    return np.stack(columns, axis=1)
