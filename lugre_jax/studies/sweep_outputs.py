"""What a sweep writes beyond its table, summary and run.json: the figure of its members
(`plots/sweep.png`), the fan charts of its saved trajectories (`studies/fan_charts.py`)
and, where `[sensitivity] global` asks, its global indices (`global_sensitivity.json`).

The engine (`sweep/engine.py`) solves and assembles; it takes this as its `finish`, which
runs before run.json is written, so a sweep whose figure could not be written is finished
by `--resume` like any other failed write. `run_sweep` here is the engine's with these
outputs: what `lugre-jax sweep` runs.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

from ..sweep import sampling
from ..sweep.config import SweepConfig
from ..sweep.engine import SweepResult
from ..sweep.engine import run_sweep as run_engine
from ..sweep.store import atomic_write_json, writing


@dataclasses.dataclass(frozen=True)
class SweepOutputs:
    """The engine's `finish`: global indices where the config asks, and the figure
    (`plots`); `run.json` gets `seconds.plots`, and a note where the table is a
    partitioned dataset, too large to load at once for either."""

    plots: bool = True

    def preload(self) -> None:
        if self.plots:
            from .. import plots  # noqa: F401 - matplotlib: ~0.5 s of CPU

    def __call__(self, config: SweepConfig, result: SweepResult) -> None:
        table, store, run = result.table, result.store, result.run
        sens = config.sensitivity
        wants_global = sens is not None and sens.global_method is not None
        if table is None:
            if self.plots or wants_global:
                run["notes"].append(f"the table is a partitioned dataset ({run['results']}), "
                                    "too large to load here at once: no plots and no global "
                                    "indices were made")  # fmt: skip
            run["seconds"]["plots"] = 0.0
            return
        if wants_global:
            from .global_sensitivity import analyse

            atomic_write_json(store.global_path, analyse(table, config))
        started = time.perf_counter()
        if self.plots:
            from .. import plots

            figure = store.plots_dir / "sweep.png"
            with writing(figure):  # matplotlib writes it: a full disk is an OSError there
                plots.sweep_figure(table, sampling.varied_names(config), figure,
                                   log_names=_log_names(config),
                                   sensitivity=config.sensitivity)  # fmt: skip
            if config.output is not None:  # the fan charts of its saved trajectories
                from . import fan_charts

                with writing(store.plots_dir / "fan_v.png"):
                    fan_charts.draw(store.root, store.plots_dir, config.resolved(), table)
        run["seconds"]["plots"] = time.perf_counter() - started


def run_sweep(config: SweepConfig, out_dir: str | Path, *, plots: bool = True,
              **options) -> SweepResult:  # fmt: skip
    """`sweep.engine.run_sweep(config, out_dir, **options)` with the sweep's figure
    (`plots`) and global indices (`SweepOutputs`)."""
    return run_engine(config, out_dir, finish=SweepOutputs(plots), **options)


def _log_names(config: SweepConfig) -> tuple[str, ...]:
    return tuple(spec.name for spec in config.params
                 if spec.scale == "log" or spec.dist == "lognormal")  # fmt: skip
