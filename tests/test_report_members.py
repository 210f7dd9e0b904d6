"""The report and figures of a sweep whose corner reaches the end of the stroke: every
member with a value counted, the plateau kept where it had settled, units everywhere, a
tornado in physical units (issue 31)."""

import json

import jax
import matplotlib.figure
import numpy as np
import pandas as pd
import pytest

import lugre_jax as lj
from lugre_jax import plots
from lugre_jax.model import names
from lugre_jax.model.steady import steady_state
from lugre_jax.studies.report import number, write_report


@pytest.fixture(scope="module")
def corner(corner_sweeps):
    result = corner_sweeps[0]
    return result, write_report(result.store.root)


def _params(row, base=(("E", 3e7),)) -> lj.Params:
    return lj.Params(m=float(row["m"]), C=float(row["C"]), Fs=float(row["Fs"]), **dict(base))


def test_end_of_stroke_members_keep_what_was_valid(corner):
    table = corner[0].table
    ended = table[table["status"] == "end_of_stroke"]
    assert 0 < len(ended) < len(table)
    for column in ("v_peak", "t_peak", "p2_peak", "t_gate0", "x_end"):
        assert ended[column].notna().all(), column
    settled = ended[ended["v_plateau"].notna()]
    unsettled = ended[ended["v_plateau"].isna()]
    assert len(settled) and len(unsettled), "the fixture must hold both kinds"
    # Against the exact steady state: the criterion (settled by half the run) leaves a
    # transient of at most ~4e-4 of the plateau (metrics.STROKE_PLATEAU_FRACTION).
    for _, row in settled.iterrows():
        exact = float(steady_state(_params(row)).v)
        assert row["v_plateau"] == pytest.approx(exact, rel=5e-4)
    # ... and against `simulate` of the same member (the diffeqsolve path, another
    # solver): the same plateau, and the same verdict for one that had not settled.
    settings = {"stop_fraction": 0.3, "gates": ((0.02, 0.05),)}
    one = lj.simulate(_params(settled.iloc[0]), t1=1.0, **settings).metrics
    assert one["status"] == "end_of_stroke"
    assert one["v_plateau"] == pytest.approx(settled.iloc[0]["v_plateau"], rel=1e-5)
    other = lj.simulate(_params(unsettled.iloc[0]), t1=1.0, **settings).metrics
    assert np.isnan(other["v_plateau"]) and np.isfinite(other["v_peak"])


def test_statistics_count_every_member_with_a_value(corner):
    result, report = corner
    table, run = result.table, result.run
    stats = pd.read_csv(report.parent / "metrics_summary.csv").set_index("metric")
    ended = int((table["status"] == "end_of_stroke").sum())
    for metric in ("v_plateau", "v_peak", "t_gate0"):  # what [sensitivity] asked for
        valid = table[metric].notna()
        assert stats.loc[metric, "members"] == run["summary"][metric]["members"] == valid.sum()
        missing = table["status"][~valid].value_counts().to_dict()
        assert run["summary"][metric]["missing"] == missing
    # v_peak: every member, the end_of_stroke ones included (they are the fastest).
    assert stats.loc["v_peak", "members"] == len(table) and ended > 0
    p50 = float(stats.loc["v_peak", "p50"].split()[0])
    assert p50 == pytest.approx(float(np.median(table["v_peak"])), rel=1e-3)
    unsettled = int(table["v_plateau"].isna().sum())
    assert stats.loc["v_plateau", "without value"] == f"end_of_stroke {unsettled}"


def test_report_says_where_the_members_ended_and_what_to_change(corner):
    result, report = corner
    text = report.read_text()
    section = text.split("## Where the members ended")[1].split("\n## ")[0]
    row = next(line for line in section.splitlines() if line.startswith("| end_of_stroke"))
    ended = result.table[result.table["status"] == "end_of_stroke"]
    assert f"m {number(ended['m'].min())}–{number(ended['m'].max())} kg" in row
    assert "shorten [simulation] t1 or lengthen the stroke" in row
    kept = int(ended["v_plateau"].notna().sum())
    assert f"{kept} of these {len(ended)} had settled" in row


def _capture_figures(monkeypatch) -> list:
    """Every figure saved while the test runs: (file, [axes' labels], [legend texts])."""
    saved = []
    original = matplotlib.figure.Figure.savefig

    def savefig(fig, path, *args, **kwargs):
        axes = [ax for ax in fig.axes if ax.get_visible()]
        saved.append((str(path), [(ax.get_xlabel(), ax.get_ylabel()) for ax in axes],
                      [t.get_text() for ax in axes if ax.get_legend()
                       for t in ax.get_legend().get_texts()]))  # fmt: skip
        return original(fig, path, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)
    return saved


def test_sweep_figure_marks_the_members_without_a_value(corner, monkeypatch, tmp_path):
    result, _ = corner
    saved = _capture_figures(monkeypatch)
    plots.sweep_figure(result.table, ["m", "C", "Fs"], tmp_path / "sweep.png")
    (_, _, legends), = saved
    missing = int(result.table["v_plateau"].isna().sum())
    # One marker per scatter panel, counting the members that have no plateau.
    assert legends == [f"no v_plateau: end_of_stroke ({missing})"] * 3


# Axes that count members or show a dimensionless index, named as such.
_COUNTS = {"members", "density", "iteration"}


def test_every_column_summary_entry_and_axis_has_a_unit(corner, monkeypatch):
    result, _ = corner
    known = {*names.UNITS.values(), *names.METRIC_UNITS.values(), *names.TRAJECTORY_UNITS.values(),
             *names.BOOKKEEPING_UNITS.values()}  # fmt: skip
    for column in result.table.columns:
        unit = names.unit(column)  # KeyError for a column without one
        if column.startswith("d_"):  # the quotient of the metric's and the parameter's
            metric, _, param = column[2:].rpartition("_d_")
            assert unit.startswith(f"{names.unit(metric)}/") or unit.startswith("(")
            assert names.unit(param) in unit and names.unit(metric) in unit, (column, unit)
        else:
            assert unit in known, (column, unit)
    for column, entry in result.run["summary"].items():
        assert entry["unit"] == names.unit(column)
    assert names.unit("d_p2_peak_d_m") == "Pa/kg" and names.label("p2_peak") == "p2_peak [bar]"
    saved = _capture_figures(monkeypatch)
    write_report(result.store.root)
    plots.sweep_figure(result.table, ["m", "C", "Fs"], result.store.root / "plots" / "x.png")
    shown = {names.unit_for_people(c)[0] for c in result.table.columns} | {"-", "m/s²"}
    assert len(saved) == 7  # three scatters, three tornados, the sweep's figure
    for path, axes, _ in saved:
        for label in (text for pair in axes for text in pair if text):
            assert label in _COUNTS or (label.endswith("]") and label.rsplit("[", 1)[1][:-1]
                                        in shown), (path, label)  # fmt: skip


def test_tornado_is_the_exact_swing_between_p10_and_p90(corner):
    result, report = corner
    table = result.table
    swing = pd.read_csv(report.parent / "swing_v_plateau.csv").set_index("param")
    assert list(swing.index) == ["C", "m", "Fs"]  # varied only, widest first; not sigma2
    medians = {p: float(np.median(table[p])) for p in ("m", "C", "Fs")}
    for name in ("C", "m"):
        lo, hi = np.percentile(table[name], [10, 90])
        ends = [float(steady_state(_params({**medians, name: x})).v) for x in (lo, hi)]
        # A first-order swing from the median derivative: within 10 % of the exact one
        # (v is nearly linear in C; m enters as a square root).
        assert swing.loc[name, "swing"] == pytest.approx(ends[1] - ends[0], rel=0.1), name
    text = report.read_text()
    assert "from its 10th to its 90th percentile" in text


def test_tornado_values_are_members_solved_at_p10_and_p90(corner):
    """Each end of a bar is the metric of a member solved at the parameter's p10 (p90),
    the others at their medians: a direct `simulate` of that member gives it, and it lies
    inside the range of the members' values (a linear estimate need not)."""
    result, report = corner
    table = result.table
    medians = {p: float(np.median(table[p])) for p in ("m", "C", "Fs")}
    settings = {"stop_fraction": 0.3, "gates": ((0.02, 0.05),)}
    for metric in ("v_plateau", "v_peak"):
        swing = pd.read_csv(report.parent / f"swing_{metric}.csv").set_index("param")
        values = table[metric].dropna()
        for name in ("m", "C", "Fs"):
            lo, hi = np.percentile(table[name], [10, 90])
            for x, column in ((lo, "low"), (hi, "high")):
                member = lj.Params(E=3e7, **{**medians, name: float(x)})
                direct = lj.simulate(member, t1=1.0, **settings).metrics[metric]
                shown = swing.loc[name, column]
                if np.isnan(direct):  # no plateau by half its run: none shown either
                    assert np.isnan(shown), (metric, name, column)
                    continue
                # The CSV keeps 7 digits; the two solves agree to the solver's tolerance.
                assert shown == pytest.approx(direct, rel=1e-5), (metric, name, column)
                assert values.min() <= shown <= values.max(), (metric, name, column)
        assert {"low_linear", "high_linear", "swing_linear"} <= set(swing.columns)


def test_two_reports_of_one_sweep_write_identical_csvs(corner, tmp_path):
    import shutil

    result, report = corner
    first = {path.name: path.read_bytes() for path in sorted(report.parent.glob("*.csv"))}
    copy = tmp_path / "sweep"
    shutil.copytree(result.store.root, copy, ignore=shutil.ignore_patterns("report"))
    again = write_report(copy)
    second = {path.name: path.read_bytes() for path in sorted(again.parent.glob("*.csv"))}
    assert first.keys() == second.keys() and "swing_v_plateau.csv" in first
    for name, data in first.items():
        assert second[name] == data, name


def test_differentiated_only_parameters_are_apart(corner):
    result, report = corner
    fixed = pd.read_csv(report.parent / "elasticities_fixed_v_plateau.csv")
    assert list(fixed["param"]) == ["sigma2"]
    varied = pd.read_csv(report.parent / "elasticities_v_plateau.csv")
    assert set(varied["param"]) == {"m", "C", "Fs"}
    # Its elasticity against the exact one (implicit-function theorem) at a member.
    row = result.table[result.table["status"] == "ok"].iloc[0]
    exact = lj.steady_state(_params(row))
    grad = jax.grad(lambda s: lj.steady_state(_params(row).replace(sigma2=s)).v)
    elasticity = float(grad(30.0)) * 30.0 / float(exact.v)
    assert row["e_v_plateau_sigma2"] == pytest.approx(elasticity, rel=1e-3, abs=1e-6)


def test_vanishing_values_print_as_zero():
    assert [number(x) for x in (4.586e-20, -2.012e-16, 0.0)] == ["0", "0", "0"]
    assert number(1.5e-9) == "1.5e-09" and number(float("nan")) == "–"


def test_run_json_summary_names_units(corner):
    run = json.loads((corner[0].store.root / "run.json").read_text())
    assert run["summary"]["p2_peak"]["unit"] == "Pa" and run["summary"]["t_gate0"]["unit"] == "s"
