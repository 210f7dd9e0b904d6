"""Sweeps: config → members → chunks → solve → metrics → store → plots.

Names are imported on first use (PEP 562): a worker process imports `sweep.executors` and
`sweep.task` only, not pandas' and SciPy's share of the engine, so it starts sooner.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_PUBLIC = {
    "ConfigError": "config",
    "SweepConfig": "config",
    "load_config": "config",
    "SweepInterrupted": "engine",
    "run_sweep": "engine",
    "members": "sampling",
    "StoreError": "store",
}
__all__ = ["ConfigError", "SweepConfig", "load_config", "SweepInterrupted", "run_sweep",
           "members", "StoreError"]  # fmt: skip  # noqa: RUF022


def __getattr__(name: str):
    if name in _PUBLIC:
        value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'lugre_jax.sweep' has no attribute '{name}'")


if TYPE_CHECKING:
    from .config import ConfigError, SweepConfig, load_config
    from .engine import SweepInterrupted, run_sweep
    from .sampling import members
    from .store import StoreError
