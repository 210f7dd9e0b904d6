"""Saved trajectories as engineers read ensembles: fan charts of each variable over time
(the median, the 25-75 % and 5-95 % bands over the saved members), the elasticities of v
over time, and the members of lowest and highest v_plateau.

Quantiles at a time are over the members still running then (a member that reached the
end of the stroke has no value after it): the chart says how many ran to the end.

The transient, where E and σ0 matter, is short beside the plateau: it ends where the
median velocity over the members reaches and stays within `SETTLED_BAND` of its largest
magnitude from its final value (`transient_end`). Where that is under `TRANSIENT_SHARE`
of the time span, every chart over time has two panels: the transient (twice its
length) beside the whole span (`time_windows`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..solver.columns import derivative_name
from ..solver.saveat import UNITS

BANDS = (0.05, 0.25, 0.5, 0.75, 0.95)
LABELS = {"x": "travel x", "v": "velocity v", "a": "acceleration a", "z": "bristle deflection z",
          "p2": "rod-chamber pressure p2", "F": "friction force F", "Q": "flow Q"}  # fmt: skip
# People read pressure in bar (the parquet keeps Pa).
SHOWN = {"p2": (1e-5, "bar")}
# An elasticity (θ/v)·∂v/∂θ is shown where |v| is at least this fraction of its largest
# median: near rest (t → 0) v → 0 and the quotient means nothing.
ELASTICITY_FLOOR = 0.02
SETTLED_BAND = 0.02  # the transient ends where the median v stays within 2 % of its final value
TRANSIENT_SHARE = 0.10  # a transient shorter than this share of the span gets a panel of its own


def transient_end(t, median) -> float:
    """The time after which `median` (a signal on the grid `t`) stays within
    `SETTLED_BAND` × its largest magnitude of its last finite value."""
    t, median = np.asarray(t, dtype=float), np.asarray(median, dtype=float)
    finite = np.isfinite(median)
    if not finite.any():
        return float(t[-1])
    final, scale = median[finite][-1], np.max(np.abs(median[finite]))
    outside = np.flatnonzero(finite & (np.abs(median - final) > SETTLED_BAND * scale))
    if not outside.size:
        return float(t[0])
    return float(t[min(outside[-1] + 1, len(t) - 1)])


def time_windows(t, median_v) -> list[tuple[float, float]]:
    """The time ranges to draw: the whole span, preceded by the transient (twice its length,
    at least 5 samples) where that is under `TRANSIENT_SHARE` of the span."""
    t = np.asarray(t, dtype=float)
    start, stop = float(t[0]), float(t[-1])
    end = transient_end(t, median_v)
    if stop <= start or end - start >= TRANSIENT_SHARE * (stop - start):
        return [(start, stop)]
    step = (stop - start) / max(len(t) - 1, 1)
    return [(start, start + max(2 * (end - start), 5 * step)), (start, stop)]


def _time_figure(windows, height: float, rows: int = 1):
    """(figure, axes (rows, len(windows))): a column per time window, sharing y per row."""
    import matplotlib.pyplot as plt

    width = 7.0 if len(windows) == 1 else 11.0
    fig, axes = plt.subplots(rows, len(windows), figsize=(width, height), sharey="row",
                             sharex="col", squeeze=False)  # fmt: skip
    for column, (start, stop) in enumerate(windows):
        for ax in axes[:, column]:
            ax.set_xlim(start, stop)
            ax.grid(alpha=0.3)
        label = "time t [s]"
        if len(windows) > 1:
            label += " (the transient)" if column == 0 else " (the whole run; shaded: left)"
            if column:
                for ax in axes[:, column]:
                    ax.axvspan(*windows[0], color="0.85", lw=0, zorder=0)
        axes[-1, column].set_xlabel(label)
    return fig, axes


def _median_v(ds) -> np.ndarray | None:
    return _bands(ds["v"].values)[2] if "v" in ds else None


def windows_of(ds) -> list[tuple[float, float]]:
    """`time_windows` of the saved members' median velocity (the whole span without v)."""
    t = ds["t"].values
    median = _median_v(ds)
    return time_windows(t, median) if median is not None else [(float(t[0]), float(t[-1]))]


def _bands(values) -> np.ndarray:
    """(5, t) quantiles over members (axis 0), ignoring the members that had ended."""
    values = np.asarray(values, dtype=np.float64)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns: NaN bands
            return np.nanquantile(values, BANDS, axis=0)


def _fan(ax, t, q, color="C0", label=""):
    ax.fill_between(t, q[0], q[4], color=color, alpha=0.18, lw=0, label="5-95 %")
    ax.fill_between(t, q[1], q[3], color=color, alpha=0.38, lw=0, label="25-75 %")
    ax.plot(t, q[2], color=color, lw=1.4, label=label or "median")


def fan_charts(ds, out: Path) -> list[Path]:
    """One fan chart per saved variable: `fan_<variable>.png` in `out`."""
    import matplotlib

    matplotlib.use("Agg")

    t = ds["t"].values
    windows = windows_of(ds)
    running = np.isfinite(ds["v"].values if "v" in ds else ds[list(ds.data_vars)[0]].values)
    count = running.shape[0]
    to_end = int(running[:, -1].sum())
    paths = []
    for name in [v for v in ("x", "v", "a", "z", "p2", "F", "Q") if v in ds.data_vars]:
        factor, unit = SHOWN.get(name, (1.0, UNITS[name]))
        q = _bands(ds[name].values) * factor
        fig, axes = _time_figure(windows, 4.0)
        for ax in axes[0]:
            _fan(ax, t, q)
        axes[0, 0].set_ylabel(f"{LABELS[name]} [{unit}]")
        fig.suptitle(f"{LABELS[name]}: {count} members"
                     + (f" ({to_end} ran to t1)" if to_end < count else ""))  # fmt: skip
        axes[0, -1].legend(loc="best", fontsize=8)
        paths.append(_save(fig, out / f"fan_{name}.png"))
    return paths


def elasticity_chart(ds, wrt, out: Path) -> Path | None:
    """(θ/v)·∂v(t)/∂θ of each parameter over time (median and bands): `elasticity_v.png`."""
    if "v" not in ds or not all(derivative_name("v", p) in ds for p in wrt):
        return None
    import matplotlib

    matplotlib.use("Agg")

    t, v = ds["t"].values, ds["v"].values
    floor = ELASTICITY_FLOOR * np.nanmax(np.abs(np.nanmedian(v, axis=0)))
    fig, axes = _time_figure(windows_of(ds), 4.5)
    for i, p in enumerate(wrt):
        theta = ds[p].values[:, None] if p in ds.coords else _base(ds, p)
        with np.errstate(all="ignore"):
            e = np.where(np.abs(v) >= floor, theta * ds[derivative_name("v", p)].values / v,
                         np.nan)  # fmt: skip
        q = _bands(e)
        color = f"C{i}"
        for ax in axes[0]:
            ax.fill_between(t, q[1], q[3], color=color, alpha=0.3, lw=0)
            ax.plot(t, q[2], color=color, lw=1.4, label=p)
    for ax in axes[0]:
        ax.axhline(0.0, color="k", lw=0.6)
    axes[0, 0].set_ylabel("elasticity (θ/v)·∂v/∂θ [-]")
    fig.suptitle("when each parameter matters: median, 25-75 % of members")
    axes[0, -1].legend(fontsize=8, ncol=2)
    return _save(fig, out / "elasticity_v.png")


def _base(ds, name: str) -> float:
    """A parameter not varied: its value shared by every member (the dataset's attrs)."""
    return float(ds.attrs.get("base", {}).get(name, np.nan))


def extreme_members(ds, table, out: Path) -> list[Path]:
    """The saved members of lowest and highest v_plateau, each drawn alone, titled with
    its varied parameters (with units) and its status."""
    import matplotlib

    matplotlib.use("Agg")

    from .. import plots
    from ..model.names import ALL_NAMES

    windows = windows_of(ds)
    varied = [name for name in ds.coords if name in ALL_NAMES]
    plateau = table.set_index("member")["v_plateau"].reindex(ds["member"].values).to_numpy()
    if not np.isfinite(plateau).any():
        return []
    names = [v for v in ("v", "p2", "F", "x", "a", "z", "Q") if v in ds.data_vars][:4]
    paths = []
    for tag, index in (("lowest", int(np.nanargmin(plateau))),
                       ("highest", int(np.nanargmax(plateau)))):  # fmt: skip
        member = int(ds["member"].values[index])
        one = ds.sel(member=member)
        fig, axes = _time_figure(windows, 2.2 * len(names) + 0.6, rows=len(names))
        for row, name in zip(axes, names, strict=True):
            factor, unit = SHOWN.get(name, (1.0, UNITS[name]))
            for ax in row:
                ax.plot(one["t"].values, one[name].values * factor, lw=1.1)
            row[0].set_ylabel(f"{name} [{unit}]")
        values = {p: float(one[p].values) for p in varied}
        status = str(one["status"].values) if "status" in one.coords else None
        fig.suptitle(f"{plots.member_title(member, values, status)}\n{tag} v_plateau "
                     f"({plateau[index]:.4g} m/s)", fontsize=10)  # fmt: skip
        paths.append(_save(fig, out / f"member_{tag}_v_plateau.png"))
    return paths


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def draw(root: str | Path, out: str | Path, config: dict | None = None,
         table=None) -> list[Path]:
    """Every trajectory figure of the sweep in `root` into `out` (none without saved
    trajectories). `config`: its resolved config (default: its run.json's); `table`: its
    results with `member` and `v_plateau` (default: read from results.parquet)."""
    import json

    from ..sweep.results import open_trajectories

    root, out = Path(root), Path(out)
    if not (root / "trajectories").is_dir():
        return []
    ds = open_trajectories(root).load()
    paths = fan_charts(ds, out)
    if config is None:
        config = json.loads((root / "run.json").read_text())["config"]
    sens = config.get("sensitivity")
    if sens and config.get("output", {}).get("sensitivities"):
        from ..model.names import DEFAULTS

        ds.attrs["base"] = {**DEFAULTS, **config.get("base", {})}
        chart = elasticity_chart(ds, sens["wrt"], out)
        paths += [chart] if chart else []
    if table is None and (root / "results.parquet").exists():
        import pandas as pd

        table = pd.read_parquet(root / "results.parquet", columns=["member", "v_plateau"])
    if table is not None and "v_plateau" in table:
        paths += extreme_members(ds, table, out)
    return paths


def report_section(root: str | Path, out: str | Path) -> list[str]:
    """The report's trajectory section (Markdown lines), its figures drawn into `out`."""
    paths = draw(root, out)
    if not paths:
        return []
    lines = ["## Trajectories", "",
             "Median and 25-75 % / 5-95 % bands over the saved members at each time "
             "(`lj.open_trajectories(DIR)` opens them as an xarray Dataset).", ""]  # fmt: skip
    for path in paths:
        lines += [f"![{path.stem}]({path.name})", ""]
    return lines
