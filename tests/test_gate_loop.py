"""The gate loop (`solver/gate_loop.py`) against the general solve (`diffeqsolve`, its
metrics from the saved steps): the same gate times and the same derivatives, the same NaN
where a gate is not crossed, and fewer steps (it stops at the last gate)."""

import dataclasses

import jax
import numpy as np
import pytest
from conftest import spread_members

import lugre_jax as lj
from lugre_jax.model.params import Params
from lugre_jax.solver import gate_loop
from lugre_jax.solver.batch import stack
from lugre_jax.solver.columns import derivative_name
from lugre_jax.solver.sensitivity import run_batch_with_jacobian
from lugre_jax.solver.status import Status

# The sampler's settings (the fused default solver, steps for metrics only), two gate pairs
# on the plateau of most members and, for some, past t1.
SETTINGS = lj.SolverSettings(t1=3.0, solver="FusedKvaerno4", max_steps=2048, n_save=0,
                             gates=((0.02, 0.06), (0.08, 0.14)), adjoint="forward")  # fmt: skip
WRT = ("C", "Fc", "m", "sigma0")
METRICS = ("t_gate0", "v_gate0", "t_gate1", "v_gate1")


@pytest.fixture(scope="module")
def members():
    return stack(spread_members(12, seed=7))


@pytest.fixture(scope="module")
def general(members):
    out = run_batch_with_jacobian(members, SETTINGS, METRICS, WRT)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def loop():
    """Gate metrics and their Jacobian in `WRT` for a batch of members, by the gate loop;
    the numbers (gate positions, t1...) an argument, so one compile serves both tests."""
    structure = SETTINGS.structure()

    def one(p: Params, numbers):
        theta = np.zeros(len(WRT))

        def outputs(delta):
            member = p.replace(**{n: getattr(p, n) + delta[i] for i, n in enumerate(WRT)})
            out = gate_loop.gate_metrics(member, structure, numbers)
            return jax.numpy.stack([out[m] for m in METRICS]), out

        jacobian, out = jax.jacfwd(outputs, has_aux=True)(theta)
        return out, jacobian

    fn = jax.jit(jax.vmap(one, in_axes=(0, None)))
    return lambda members, settings: jax.device_get(fn(members, settings.numbers()))


def test_gate_times_and_derivatives_equal_the_general_solve(members, general, loop):
    out, jacobian = loop(members, SETTINGS)
    usable = np.isin(general["status"], [Status.OK, Status.END_OF_STROKE])
    assert usable.all()
    # Some members cross the second gate pair before t1 and some do not: both cases.
    crossed = np.isfinite(general["t_gate1"])
    assert 0 < crossed.sum() < len(crossed)
    for i, metric in enumerate(METRICS):
        np.testing.assert_allclose(out[metric], general[metric], rtol=1e-12, atol=0,
                                   equal_nan=True, err_msg=metric)  # fmt: skip
        for j, name in enumerate(WRT):
            expected = general[derivative_name(metric, name)]
            defined = np.isfinite(general[metric])
            # Relative to the largest of the members' (some are ~0: σ0 barely moves a gate).
            scale = np.max(np.abs(expected[defined]))
            np.testing.assert_allclose(jacobian[defined, i, j], expected[defined], rtol=1e-9,
                                       atol=1e-9 * scale, err_msg=derivative_name(metric, name))
            assert np.all(np.isfinite(jacobian[defined, i, j]))
    # Where every gate is crossed the loop ends there; otherwise it runs as far (to t1).
    assert np.all(out["num_steps"][crossed] < general["num_steps"][crossed])
    assert np.all(out["status"][~crossed] == Status.OK)
    np.testing.assert_array_equal(out["num_steps"][~crossed], general["num_steps"][~crossed])


def test_a_gate_past_the_end_of_the_stroke_is_nan(members, loop):
    # The stroke ends at stop_fraction × 0.2 m = 0.19 m: a lower gate at 0.195 m is never
    # crossed, the upper one (0.15 m) is; the first gate pair is unaffected.
    settings = dataclasses.replace(SETTINGS, t1=8.0, gates=((0.02, 0.06), (0.15, 0.195)))
    out, _ = loop(members, settings)
    assert np.all(out["status"] == Status.END_OF_STROKE)
    assert np.all(np.isnan(out["t_gate1"])) and np.all(np.isnan(out["v_gate1"]))
    first, _ = loop(members, SETTINGS)
    np.testing.assert_array_equal(out["t_gate0"], first["t_gate0"])


def test_supports_gate_metrics_only():
    structure = SETTINGS.structure()
    assert gate_loop.supports(structure, ("t_gate0", "v_gate1"))
    assert not gate_loop.supports(structure, ("t_gate0", "v_plateau"))
    assert not gate_loop.supports(structure, ("t_gate2",))  # only two gates
    assert not gate_loop.supports(structure, ())
    reuse = dataclasses.replace(SETTINGS, jacobian_reuse=3).structure()
    assert not gate_loop.supports(reuse, ("t_gate0",))
