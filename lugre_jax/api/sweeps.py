"""`lugre_jax.run_sweep`: a sweep from Python on the worker pool this process keeps
(`execution.warm`: a second sweep starts no process), its result a `Sweep`."""

from __future__ import annotations

import functools
import os
from pathlib import Path
from typing import Any

from .. import runtime
from ..studies.sweep_outputs import SweepOutputs
from ..sweep.config import SweepConfig, parse_config
from ..sweep.engine import SweepInterrupted
from ..sweep.engine import run_sweep as run_engine
from ..sweep.results import annotate, open_trajectories
from . import inputs


class Sweep:
    """A finished sweep, as `run_sweep` returns it.

    - `table`: one row per member, in member order, SI units (a pandas DataFrame whose
      `attrs` are `lugre_jax.load`'s); None where it is a partitioned dataset, too large
      to hold in memory (`run["results"]` names it);
    - `run`: run.json's contents (a dict: `status_counts`, `seconds`, the summary, ...);
    - `trajectories`: the saved trajectories as `lugre_jax.open_trajectories` gives them
      (an xarray Dataset, opened on first access, read lazily); None where the config
      has no `[output]`;
    - `out`: the directory the sweep wrote; `temporary`: whether it is removed at exit.
    """

    def __init__(self, table, run: dict[str, Any], out: Path, temporary: bool):
        self.table, self.run, self.out, self.temporary = table, run, out, temporary

    @functools.cached_property
    def trajectories(self):
        return None if self.run["config"].get("output") is None else open_trajectories(self.out)

    def __repr__(self) -> str:
        counts = ", ".join(f"{k}: {v}" for k, v in sorted(self.run["status_counts"].items()))
        table = ("a partitioned dataset" if self.table is None
                 else f"{len(self.table)} rows × {len(self.table.columns)} columns")  # fmt: skip
        saved = ("none saved" if self.run["config"].get("output") is None
                 else "saved, opened on access")  # fmt: skip
        where = f"{self.out} (temporary: removed at exit)" if self.temporary else f"{self.out}"
        return (f"<Sweep of {self.run['members']} members ({counts}) in {where}; table: "
                f"{table}; trajectories: {saved}>")  # fmt: skip


class _Outputs(SweepOutputs):
    """The CLI's outputs of a sweep (`SweepOutputs`), and float64 in this process, set up
    while the workers solve: its import of JAX (~1 s of CPU) would else come after them."""

    def preload(self) -> None:
        super().preload()
        runtime.configure_once()


def run_sweep(config: str | os.PathLike | dict[str, Any] | SweepConfig,
              out: str | os.PathLike | None = None, *, resume: bool = False,
              replace: bool = False, extend: int = 0, progress: bool = True,
              plots: bool = False, **overrides: Any) -> Sweep:  # fmt: skip
    """Run every member of a sweep config, as `lugre-jax sweep` does, on the worker pool
    this process keeps between calls (started by the first; `lugre_jax.close()` ends it).

    **Arguments:**

    - `config`: a TOML file's path, a dict of the config's tables (`{"sweep": {"n": 512},
      "params": {...}}`) or a loaded `SweepConfig` (`lugre_jax.sweep.load_config`).
    - `out`: the output directory (as the CLI's `--out`); None: a new temporary
      directory, removed when the interpreter exits (`Sweep.out` says where).
    - `resume`, `replace`, `extend`: as the CLI's `--resume`, `--replace`, `--extend N`.
    - `progress`: a progress bar (a widget in a Jupyter notebook); `plots`: draw
      `out/plots/` as the CLI does (off: a notebook draws its own from the table).
    - `**overrides`: config keys to replace, as the CLI's `--set`: nested
      (`sweep={"n": 512}`, `params={"m": {"low": 40.0}}`, merged key by key) or dotted
      (`**{"sweep.n": 512}`); not with a loaded config.

    Float64 and the compilation cache are set up in this process if they were not
    (`runtime.configure_once`).

    **Raises:** `ConfigError`, `InputError`, `StoreError`, `SizeError` (all
    `lugre_jax.errors.UsageError`s) before anything is written; `SweepInterrupted` on
    Ctrl-C, the members solved so far saved (`resume=True` continues).
    """
    loaded, _ = inputs.parsed(config, overrides, SweepConfig, "sweep", parse_config)
    if loaded.execution.workers == 0:
        runtime.configure_once()  # this process solves: float64 before JAX's first array
    directory, temporary = inputs.output_dir(out, "sweep")
    try:
        result = run_engine(loaded, directory, resume=resume, replace=replace, extend=extend,
                            progress=progress, finish=_Outputs(plots), warm=True)  # fmt: skip
    except SweepInterrupted:
        raise  # what was solved is kept, to resume
    except BaseException:
        if temporary:
            inputs.remove(directory)
        raise
    runtime.configure_once()  # done by the preload already, unless it is still at it
    table = None if result.table is None else annotate(result.table, result.run)
    return Sweep(table, result.run, result.store.root, temporary)
