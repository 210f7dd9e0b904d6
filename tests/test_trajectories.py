"""Trajectories of a sweep ([output]): values and sensitivities on the grid against
`simulate`, SciPy's Radau, CVODES's forward sensitivities and finite differences; files,
laziness, early ends, bad input, and a resume after SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.execution.executors import InProcess
from lugre_jax.model.params import Params
from lugre_jax.model.reference import solve_reference
from lugre_jax.studies.sweep_outputs import run_sweep
from lugre_jax.sweep import load_config

T1 = 2.0
# Six members, some of which (throttle open) reaches the end of the stroke before t1.
CONFIG = f"""
[sweep]
method = "grid"
[params.m]
values = [40.0, 80.0, 120.0]
[params.C]
values = [3e-7, 8e-7]
[simulation]
t1 = {T1}
[sensitivity]
metrics = ["v_plateau"]
wrt = ["m", "C"]
[output]
times = {{ start = 0.0, stop = {T1}, step = 0.01 }}
trajectories = "all"
variables = ["x", "v", "p2", "F"]
sensitivities = true
[execution]
workers = 0
width = 8
segment = 2
"""
SOLVE = {"solver": "FusedKvaerno4", "max_steps": 2048}  # the sweep's solver settings


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    root = tmp_path_factory.mktemp("trajectories")
    config = load_config(write(root, CONFIG))
    result = run_sweep(config, root / "out", executor=InProcess(), progress=False, plots=False)
    return result, lj.open_trajectories(root / "out"), config


def _member(table: pd.DataFrame, member: int) -> Params:
    row = table[table["member"] == member].iloc[0]
    return Params(m=float(row["m"]), C=float(row["C"]))


def test_opened_lazily_with_the_members_coordinates(swept):
    result, ds, _ = swept
    table = result.table
    assert list(ds["member"].values) == list(table["member"])
    assert ds.sizes == {"member": 6, "t": 201}
    np.testing.assert_allclose(ds["t"].values, np.linspace(0.0, T1, 201), rtol=0, atol=1e-14)
    assert type(ds["v"].data).__module__.startswith("dask")  # nothing read yet
    assert set(ds.data_vars) == {"x", "v", "p2", "F", "d_x_d_m", "d_x_d_C", "d_v_d_m",
                                 "d_v_d_C", "d_p2_d_m", "d_p2_d_C", "d_F_d_m", "d_F_d_C"}
    assert list(ds["status"].values) == list(table["status"])
    np.testing.assert_array_equal(ds["m"].values, table["m"])
    # One trajectory file per part, of the same name.
    names = sorted(p.name for p in (result.store.root / "trajectories").glob("*.parquet"))
    assert names == sorted(p.name for p in result.store.part_files())


def test_every_variable_and_coordinate_has_units_and_a_long_name(swept):
    result, ds, _ = swept
    for name in [*ds.data_vars, *ds.coords]:
        assert ds[name].attrs.get("units") and ds[name].attrs.get("long_name"), name
    # SI, as the table: a derivative in units of its variable per unit of its parameter.
    expected = {"v": "m/s", "p2": "Pa", "t": "s", "m": "kg", "d_v_d_m": "(m/s)/kg",
                "d_p2_d_C": "Pa/(m^3/(s*Pa^0.5))", "d_x_d_m": "m/kg", "v_plateau": "m/s",
                "t_end": "s", "member": "-"}  # fmt: skip
    assert {k: ds[k].attrs["units"] for k in expected} == expected
    assert ds["v"].attrs["long_name"] == "piston velocity"
    assert ds["d_v_d_m"].attrs["long_name"] == "d(piston velocity)/d(load mass (steel plates))"


def test_the_members_metrics_are_coordinates(swept):
    """The fastest member picked without a join: its metrics ride along `member`."""
    result, ds, _ = swept
    table = result.table.set_index("member").loc[ds["member"].values]
    for name in ("v_plateau", "v_peak", "t_peak", "p2_peak", "x_end", "t_settle", "m", "C"):
        assert ds[name].dims == ("member",)
        np.testing.assert_array_equal(ds[name].values, table[name].to_numpy())
    fastest = ds.isel(member=int(ds.v_plateau.argmax("member")))
    assert int(fastest["member"]) == int(result.table.loc[result.table["v_plateau"].idxmax(),
                                                          "member"])  # fmt: skip
    assert float(fastest["v_plateau"]) == result.table["v_plateau"].max()


def test_values_equal_simulate_on_the_same_steps(swept):
    result, ds, _ = swept
    ends = 0
    for member in ds["member"].values:
        params = _member(result.table, member)
        run = lj.simulate(params, t1=T1, n_save=201, **SOLVE)
        reached = np.asarray(run.trajectory["t"])
        for name in ("x", "v", "p2", "F"):
            saved = ds[name].sel(member=member).values
            expected = np.asarray(run.trajectory[name])
            # Up to the end of its run, then missing: never extrapolated.
            np.testing.assert_allclose(saved[: len(reached)], expected, rtol=1e-9,
                                       atol=1e-9 * np.abs(expected).max())  # fmt: skip
            assert np.isnan(saved[len(reached):]).all()
        status = str(ds["status"].sel(member=member).values)
        if status == "end_of_stroke":
            ends += 1
            t_end = float(ds["t_end"].sel(member=member))
            assert np.isnan(ds["v"].sel(member=member).values[ds["t"].values > t_end]).all()
    assert ends >= 1  # the heavy members with the throttle open


def test_values_against_radau(swept):
    result, ds, _ = swept
    times = ds["t"].values
    for member in ds["member"].values[:3]:
        params = _member(result.table, member)
        ref = solve_reference(params, T1, rtol=1e-10, atol=1e-10, t_eval=times)
        v = ds["v"].sel(member=member).values
        ok = ~np.isnan(v)
        assert np.abs(v[ok] - ref.y[1][: ok.sum()]).max() <= 1e-4 * np.abs(ref.y[1]).max()


# Times across the transient and the plateau where dv/dθ is far from zero.
CHECK_TIMES = (0.05, 0.2, 0.6, 1.5)


def test_sensitivities_against_cvodes(swept):
    from lugre_jax.peers import cvodes

    result, ds, _ = swept
    member = int(ds["member"].values[2])  # m = 80, C = 3e-7: ok to t1
    params = _member(result.table, member)
    members = {"m": np.array([float(params.m)]), "C": np.array([float(params.C)])}
    for t in CHECK_TIMES:
        reference = cvodes.solve_members_sensitivity(members, ("m", "C"), t1=t, rtol=1e-10,
                                                     atol=1e-10)["d_v_end"][0]  # fmt: skip
        for k, name in enumerate(("m", "C")):
            saved = float(ds[f"d_v_d_{name}"].sel(member=member, t=t, method="nearest"))
            assert abs(saved - reference[k]) <= 1e-3 * abs(reference[k]), (t, name)


def test_sensitivities_against_finite_differences(swept):
    result, ds, _ = swept
    member = int(ds["member"].values[1])
    params = _member(result.table, member)
    for name in ("m", "C"):
        theta = float(getattr(params, name))
        h = 1e-4 * theta
        # Tight tolerances (the same compiled solve as above: they are numbers).
        runs = [lj.simulate(params.replace(**{name: theta + s * h}), t1=T1, n_save=201,
                            rtol=1e-9, atol=1e-9, **SOLVE) for s in (1, -1)]  # fmt: skip
        assert all(run.metrics["status"] == "ok" for run in runs)
        fd = (runs[0].trajectory["v"] - runs[1].trajectory["v"]) / (2 * h)
        saved = ds[f"d_v_d_{name}"].sel(member=member).values
        assert np.abs(saved - fd).max() <= 2e-3 * np.abs(fd).max(), name


def test_no_output_table_changes_nothing(swept):
    _, _, config = swept
    plain = load_config(write(Path(config.path).parent, CONFIG.split("[output]")[0] +
                              CONFIG.split("sensitivities = true")[1], "plain.toml"))  # fmt: skip
    assert plain.output is None and "output" not in plain.resolved()


def test_a_saved_subset_equals_the_same_members_saved_with_all(swept, tmp_path):
    """Saved members listed by id run in a loop of their own (`subset_width` slots), the
    others in the plain loop: the same rows as the sweep that saves all, the trajectories
    of exactly those members, equal to theirs there."""
    result, ds, _ = swept
    text = CONFIG.replace('trajectories = "all"', "trajectories = [1, 4]")
    subset = run_sweep(load_config(write(tmp_path, text)), tmp_path / "out",
                       executor=InProcess(), progress=False, plots=False)  # fmt: skip
    columns = [c for c in result.table.columns if c != "num_steps"]
    pd.testing.assert_frame_equal(subset.table[columns], result.table[columns],
                                  check_exact=False, rtol=1e-9, atol=0.0)  # fmt: skip
    saved = lj.open_trajectories(tmp_path / "out")
    assert sorted(saved["member"].values.tolist()) == [1, 4]
    for name in ("v", "p2", "d_v_d_m"):
        np.testing.assert_allclose(saved[name].sel(member=[1, 4]).values,
                                   ds[name].sel(member=[1, 4]).values, rtol=1e-9, atol=1e-15)


BAD = {
    "a time past t1": ("times = { start = 0.0, stop = 3.0, step = 0.01 }", "[0, t1]"),
    "a step of zero": ("times = { start = 0.0, stop = 1.0, step = 0.0 }", "positive"),
    "an unknown variable": ('times = [0.1, 0.2]\nvariables = ["v", "speed"]', "speed"),
    "more members than the sweep": ("times = [0.1]\ntrajectories = 7", "has 6 members"),
    "a member it does not have": ("times = [0.1]\ntrajectories = [2, 9]", "0 to 5"),
    "times not increasing": ("times = [0.2, 0.1]", "increasing"),
    "an unknown key": ("times = [0.1]\nsave = 3", "unknown key"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_output_refused_with_one_line(tmp_path, capsys, case):
    table, expected = BAD[case]
    text = CONFIG.split("[output]")[0] + "[output]\n" + table + "\n[execution]\nworkers = 0\n"
    out = tmp_path / "out"
    assert cli.main(["sweep", str(write(tmp_path, text)), "--out", str(out),
                     "--no-progress"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err, err
    assert not out.exists()


_SLOW_CLI = """
import sys, time
from lugre_jax.sweep import store
write = store.SweepStore.write_part
def slow(self, *args, **kwargs):
    out = write(self, *args, **kwargs)
    time.sleep(0.5)
    return out
store.SweepStore.write_part = slow
from lugre_jax import cli
sys.exit(cli.main(sys.argv[1:]))
"""


def test_resume_after_sigkill_saves_each_trajectory_once(swept, tmp_path):
    _, reference, _ = swept
    out = tmp_path / "out"
    config = write(tmp_path, CONFIG)
    args = ["sweep", str(config), "--out", str(out), "--no-progress", "--no-plots"]
    proc = subprocess.Popen([sys.executable, "-c", _SLOW_CLI, *args],
                            env=dict(os.environ, PYTHONUNBUFFERED="1"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)  # fmt: skip
    deadline = time.monotonic() + 300
    while not list((out / "parts").glob("main-*.parquet")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    # A trajectory file whose part never came (killed between the two writes): removed.
    orphan = out / "trajectories" / "main-000099.parquet"
    orphan.write_bytes((out / "trajectories" / "main-000000.parquet").read_bytes())
    assert cli.main([*args, "--resume"]) == 0
    assert not orphan.exists()
    ds = lj.open_trajectories(out)
    files = sorted((out / "trajectories").glob("*.parquet"))
    listed = [m for f in files
              for m in json.loads(pq.read_schema(f).metadata[b"lugre_jax.members"])]
    assert sorted(listed) == list(range(6))  # each member's trajectory exactly once
    for name in ("v", "p2", "d_v_d_m"):
        np.testing.assert_allclose(ds[name].values, reference[name].values, rtol=1e-13,
                                   equal_nan=True)  # fmt: skip
