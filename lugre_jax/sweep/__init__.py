"""Sweeps: config → members → segments → solve (an executor, `lugre_jax/execution/`) →
metrics → store → table (the figure of a sweep is drawn above this layer:
`studies/sweep_outputs.py`).

Names are imported on first use (PEP 562), so that importing one module of the package
does not import pandas' and SciPy's share of the engine.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from .._lazy import lazy_getattr

_PUBLIC = {
    "ConfigError": "config",
    "SweepConfig": "config",
    "load_config": "config",
    "SweepInterrupted": "engine",
    "run_sweep": "engine",
    "members": "sampling",
    "Plan": "preflight",
    "plan": "preflight",
    "StoreError": "store",
    "SizeError": "size",
}
__all__ = ["ConfigError", "SweepConfig", "load_config", "SweepInterrupted", "run_sweep",
           "members", "Plan", "plan", "StoreError", "SizeError"]  # fmt: skip  # noqa: RUF022


__getattr__ = lazy_getattr(__name__, _PUBLIC)


if TYPE_CHECKING:
    from .config import ConfigError, SweepConfig, load_config
    from .engine import SweepInterrupted, run_sweep
    from .preflight import Plan, plan
    from .sampling import members
    from .size import SizeError
    from .store import StoreError
