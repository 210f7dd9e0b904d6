"""Two sweeps compared (`compare-sweeps`), a sweep's table exported (`export --csv`) and
loaded (`lugre_jax.load`) (issue 31)."""

import shutil

import numpy as np
import pandas as pd
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.model.steady import steady_state
from lugre_jax.studies.compare_sweeps import compare_sweeps


def _exact_plateaus(table: pd.DataFrame, m0: float) -> np.ndarray:
    """The exact steady state of each member that has a v_plateau (the sweeps' base: E)."""
    rows = table[table["v_plateau"].notna()]
    return np.array([float(steady_state(lj.Params(m=r.m, C=r.C, Fs=r.Fs, E=3e7, m0=m0)).v)
                     for r in rows.itertuples()])  # fmt: skip


def _interval(text: str) -> tuple[float, float]:
    lo, hi = (float(x) for x in text.strip("[]").split(","))
    return lo, hi


def test_compare_shows_the_shift_the_steady_state_predicts(corner_sweeps, tmp_path, capsys):
    a, b = corner_sweeps
    out = tmp_path / "cmp"
    assert cli.main(["compare-sweeps", str(a.store.root), str(b.store.root),
                     "--out", str(out)]) == 0  # fmt: skip
    assert capsys.readouterr().out.startswith(f"wrote {out}/: compare.csv, compare.md")
    rows = pd.read_csv(out / "compare.csv").set_index("metric")
    exact_a, exact_b = _exact_plateaus(a.table, 3.0), _exact_plateaus(b.table, 13.0)
    predicted = np.median(exact_b) - np.median(exact_a)
    assert predicted > 0  # a heavier tare descends faster
    lo, hi = _interval(rows.loc["v_plateau", "shift p50 interval"])
    assert lo <= predicted <= hi
    assert rows.loc["v_plateau", "shift p50"] == pytest.approx(predicted, rel=0.05)
    # The same members in both: each member's own shift, whose median is tight.
    both = a.table["v_plateau"].notna() & b.table["v_plateau"].notna()
    each = _exact_plateaus(b.table[both], 13.0) - _exact_plateaus(a.table[both], 3.0)
    lo, hi = _interval(rows.loc["v_plateau", "member shift p50 interval"])
    assert 0 < lo <= np.median(each) <= hi
    text = (out / "compare.md").read_text()
    assert "B differs from A in: base.m0: 3.0 → 13.0" in text
    assert "Elasticities side by side" in text and (out / "distributions.png").exists()


def test_compare_refuses_sweeps_of_other_parameters(corner_sweeps, tmp_path, capsys):
    a, _ = corner_sweeps
    other = tmp_path / "other"
    shutil.copytree(a.store.root, other, ignore=shutil.ignore_patterns("report", "parts"))
    pd.read_parquet(other / "results.parquet").drop(columns=["Fs"]).to_parquet(
        other / "results.parquet")  # fmt: skip
    code = cli.main(["compare-sweeps", str(a.store.root), str(other), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert "varies m, C, Fs" in err and "the same varied parameters" in err
    assert not (tmp_path / "x").exists()


def test_export_writes_the_whole_table_with_units(corner_sweeps, tmp_path, capsys):
    a, _ = corner_sweeps
    path = tmp_path / "table.csv"
    assert cli.main(["export", str(a.store.root), "--csv", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {path}"
    exported = pd.read_csv(path)
    assert len(exported) == len(a.table)
    assert {"member [-]", "m [kg]", "v_plateau [m/s]", "p2_peak [Pa]", "t_gate0 [s]", "status",
            "e_v_plateau_m [-]", "d_v_plateau_d_m [(m/s)/kg]"} <= set(exported.columns)
    assert np.allclose(exported["v_plateau [m/s]"], a.table["v_plateau"], rtol=1e-9,
                       equal_nan=True)  # fmt: skip


def test_load_returns_the_table_with_its_config_and_run(corner_sweeps):
    a, _ = corner_sweeps
    table = lj.load(a.store.root)
    pd.testing.assert_frame_equal(table, a.table)
    assert table.attrs["config"]["base"]["m0"] == 3.0
    assert table.attrs["run"]["members"] == len(table)
    assert table.attrs["units"]["p2_peak"] == "Pa"
    with pytest.raises(FileNotFoundError, match="is .* a finished sweep"):
        lj.load(a.store.root / "plots")


def test_compare_sweeps_api_matches_the_command(corner_sweeps, tmp_path):
    a, b = corner_sweeps
    path = compare_sweeps(a.store.root, b.store.root, tmp_path / "api")
    assert path.name == "compare.md" and "v_plateau" in path.read_text()
