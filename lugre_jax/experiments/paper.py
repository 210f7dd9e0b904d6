"""The paper's reported numbers and measured tables, and what the model says of them.

Nguyen, Pham, Bui, "Using LuGre friction model to simulate the dynamic motion of hydraulic
cylinders": simulated plateau about 0.061 m/s (Fig. 7), acceleration ripple about
0.05 m/s² (Fig. 6), and Tables 2-4: times over 60 mm between two fiber gates at three
positions of the stroke, five runs each.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..model.params import Params
from ..model.steady import steady_velocity

REPORTED_PLATEAU = 0.061  # m/s, Fig. 7 and Section 3
REPORTED_RIPPLE = 0.05  # m/s², Fig. 6
GATE_DISTANCE = 0.060  # m
PRINTED_STROKE = 0.300  # m, Section 1; the model's V0/A2 is only 0.200 m

# Measured times [s] over the 60 mm between the gates (Tables 2, 3, 4).
MEASURED_TIMES: dict[str, tuple[float, ...]] = {
    "beginning": (1.040, 1.125, 1.070, 1.062, 1.088),
    "middle": (0.982, 0.963, 0.975, 0.946, 0.955),
    "end": (0.960, 0.952, 0.966, 0.986, 0.967),
}

# Upper gate position [m below the upper dead point] for each table. The paper gives only
# the first: 50 mm. Assumed here: 'middle' centred on the middle of the model's stroke
# (V0/A2 = 200 mm: gates at 70-130 mm); 'end' with its lower gate 20 mm before the model's
# end of stroke (120-180 mm; runs stop at 95% of the stroke, 190 mm). The printed 300 mm
# stroke does not fit V0 = 628.32e-6 m³.
GATE_UPPER: dict[str, float] = {"beginning": 0.050, "middle": 0.070, "end": 0.120}


def gate_pairs() -> tuple[tuple[float, float], ...]:
    return tuple((upper, upper + GATE_DISTANCE) for upper in GATE_UPPER.values())


def measured_summary() -> dict[str, dict[str, float]]:
    """Mean and sample standard deviation of times and velocities per gate position."""
    out = {}
    for position, times in MEASURED_TIMES.items():
        t = np.asarray(times)
        v = GATE_DISTANCE / t
        out[position] = {
            "t_mean": float(t.mean()),
            "t_std": float(t.std(ddof=1)),
            "v_mean": float(v.mean()),
            "v_std": float(v.std(ddof=1)),
            "runs": len(t),
        }
    return out


def parameter_for_plateau(name: str, target: float, params: Params | None = None) -> float:
    """The value of one parameter that makes the exact plateau equal `target` [m/s].

    A Newton root find on log(θ), through the differentiable `steady_state`.
    """
    params = Params() if params is None else params
    start = jnp.log(jnp.asarray(getattr(params, name), dtype=float))

    def fn(log_value, args):
        return jnp.log(steady_velocity(params.replace(**{name: jnp.exp(log_value)}))) - jnp.log(
            target
        )

    sol = optx.root_find(fn, optx.Newton(rtol=1e-12, atol=1e-12), start, max_steps=100)
    return float(jax.device_get(jnp.exp(sol.value)))
