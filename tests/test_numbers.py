"""Numeric settings are traced inputs of the compiled solve: one compile serves every value
of t1, the tolerances, dt_max, stop_fraction, the controller coefficients, the chord
tolerance κ and the gate positions; each value is honoured (checked against SciPy)."""

import dataclasses
import json

import jax
import numpy as np
import pandas as pd
import pytest

from lugre_jax import Params, SolverSettings, sweep
from lugre_jax.compiled import export_path
from lugre_jax.model.reference import solve_reference
from lugre_jax.solver import slots
from lugre_jax.solver.member import member_metrics
from lugre_jax.studies.sweep_outputs import run_sweep

BASE = SolverSettings(t1=1.0, solver="FusedKvaerno3", n_save=0)
VARIANTS = {
    "t1": {"t1": 0.8},
    "tolerances": {"rtol": 3e-7, "atol": 3e-7},
    "dt_max": {"dt_max": 0.01},
    "stop_fraction": {"stop_fraction": 0.15},
    "controller": {"pcoeff": 0.2, "icoeff": 0.4},
    "kappa": {"kappa": 0.05},
    "gates": {"gates": ((0.01, 0.03),)},
}


@pytest.fixture(scope="module")
def traced_once():
    """member_metrics jitted with the numbers as arguments, run at BASE and every variant;
    and how many times it was traced."""
    params = Params()
    structure = BASE.structure()
    traces = []

    def fn(numbers):
        traces.append(1)  # runs only while tracing
        return member_metrics(params, structure, numbers)

    jitted = jax.jit(fn)
    out = {"base": jitted(BASE.numbers())}
    for name, change in VARIANTS.items():
        settings = dataclasses.replace(BASE, **change)
        assert settings.structure() == structure
        out[name] = jitted(settings.numbers())
    out = {k: {m: np.asarray(v) for m, v in metrics.items()} for k, metrics in out.items()}
    return out, len(traces), jitted._cache_size()


def test_every_numeric_setting_shares_one_compile(traced_once):
    _, traces, cache_size = traced_once
    assert traces == 1 and cache_size == 1


def _reference(t1: float, **kw):
    return solve_reference(Params(), t1, rtol=1e-10, atol=1e-10, dense_output=True, **kw)


def test_each_value_is_honoured(traced_once):
    out, _, _ = traced_once
    base = out["base"]
    # t1: the run ends at the new end time, with v(t1) of the reference there.
    for name, t1 in (("base", 1.0), ("t1", 0.8)):
        ref = _reference(t1)
        assert out[name]["t_end"] == pytest.approx(t1, rel=1e-12)
        assert out[name]["x_end"] == pytest.approx(ref.y[0, -1], rel=1e-4)
    # Tighter tolerances and a smaller dt_max: more steps, the same answer within the
    # tolerance; the controller's coefficients and κ change the steps, not the answer.
    assert out["tolerances"]["num_steps"] > base["num_steps"]
    assert out["dt_max"]["num_steps"] >= BASE.t1 / 0.01
    for name in ("tolerances", "dt_max", "controller", "kappa"):
        assert out[name]["v_plateau"] == pytest.approx(base["v_plateau"], rel=2e-5), name
    assert out["controller"]["num_steps"] != base["num_steps"]
    # stop_fraction: the run ends where the piston has used that fraction of the stroke.
    p = Params()
    stop = out["stop_fraction"]
    assert stop["status"] == 1 and stop["x_end"] == pytest.approx(0.15 * p.V0 / p.A2, rel=1e-6)
    assert stop["t_end"] < BASE.t1
    # Gate positions: the travel time between the new gates, from the reference's dense
    # trajectory.
    ref = _reference(1.0)
    t = np.linspace(0, 1.0, 200_001)
    x = ref.sol(t)[0]
    crossing = [t[np.argmax(x >= g)] for g in (0.01, 0.03)]
    assert out["gates"]["t_gate0"] == pytest.approx(crossing[1] - crossing[0], abs=2e-5)
    assert np.isnan(base["t_gate0"])  # the default gates (0.05, 0.11) lie beyond x(1 s)


def test_the_export_key_ignores_the_numbers():
    """The exported slot loop is keyed by its layout only: every what-if finds it."""
    keys = {export_path("slots", slots.Layout(dataclasses.replace(BASE, **change).structure()))
            for change in VARIANTS.values()}  # fmt: skip
    assert len(keys) == 1


def test_a_sweep_after_a_new_t1_compiles_nothing(tmp_path, monkeypatch):
    """A sweep in an empty cache compiles and exports its solve (and saves its compiled
    executable); the same sweep with another t1 and rtol loads the executable and adds
    nothing to the cache; and the first settings again give the first table exactly."""
    cache = tmp_path / "cache"
    monkeypatch.setenv("LUGRE_JAX_CACHE", str(cache))
    text = ('[sweep]\nmethod = "sobol"\nn = 16\n[params.m]\nlow = 40.0\nhigh = 120.0\n'
            "[simulation]\nt1 = {t1}\nrtol = {rtol}\n[execution]\nworkers = 1\n")  # fmt: skip
    runs = []
    tables = []
    for i, (t1, rtol) in enumerate(((1.0, 1e-6), (0.7, 2e-6), (1.0, 1e-6))):
        config = tmp_path / f"sweep{i}.toml"
        config.write_text(text.format(t1=t1, rtol=rtol))
        result = run_sweep(sweep.load_config(config), tmp_path / f"out{i}",
                                 progress=False, plots=False)  # fmt: skip
        assert (result.table["status"] == "ok").all()
        assert np.allclose(result.table["t_end"], t1, rtol=1e-12)
        files = sorted(p.relative_to(cache) for p in cache.rglob("*") if p.is_file()
                       and not p.name.endswith(".lock"))  # fmt: skip
        run = json.loads((tmp_path / f"out{i}" / "run.json").read_text())
        (worker,) = run["executor"]["per_worker"].values()
        runs.append((files, set(worker["solves"].values())))
        tables.append(result.table)
    (first_files, first), (second_files, second), (third_files, third) = runs
    assert first == {"traced"} and second == third == {"executable"}
    assert any(p.suffix == ".xla" for p in first_files)
    assert first_files and second_files == first_files == third_files
    pd.testing.assert_frame_equal(tables[2], tables[0])
    # An export whose executable is gone (a cache from before executables were saved):
    # compiled afresh once (XLA's cached copy serializes without its code), then loaded.
    for p in cache.rglob("*.xla"):
        p.unlink()
    origins = []
    for i in (3, 4):
        result = run_sweep(sweep.load_config(tmp_path / "sweep0.toml"), tmp_path /
                                 f"out{i}", progress=False, plots=False)  # fmt: skip
        run = json.loads((tmp_path / f"out{i}" / "run.json").read_text())
        (worker,) = run["executor"]["per_worker"].values()
        origins.append(set(worker["solves"].values()))
        pd.testing.assert_frame_equal(result.table, tables[0])
    assert origins == [{"file"}, {"executable"}]
    # Gone again: both of XLA's copies are in its cache now, and a copy from that cache
    # serializes without its code (it would fail when run): none is saved, the export is
    # used as it is.
    for p in cache.rglob("*.xla"):
        p.unlink()
    result = run_sweep(sweep.load_config(tmp_path / "sweep0.toml"), tmp_path / "out5",
                             progress=False, plots=False)  # fmt: skip
    run = json.loads((tmp_path / "out5" / "run.json").read_text())
    (worker,) = run["executor"]["per_worker"].values()
    assert set(worker["solves"].values()) == {"file"} and not list(cache.rglob("*.xla"))
    pd.testing.assert_frame_equal(result.table, tables[0])
