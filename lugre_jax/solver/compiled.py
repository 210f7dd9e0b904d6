"""Compile once per machine: traced solves exported to disk with `jax.export`.

A fresh process spends seconds tracing diffrax before XLA even starts (the persistent
compilation cache only saves the XLA part): ~5 s for a batch solve, ~10 s for the one-member
simulation of `lugre-jax simulate`. The traced function is therefore serialized next to
that cache; another process deserializes it (milliseconds) and gets the XLA executable
from the persistent cache, without importing diffrax at all. The key covers everything
the trace depends on: the function's name and arguments (solver settings, batch shape,
sensitivity request), the JAX version and this package's source. Where export is not
possible (callbacks from equinox's runtime checks, which `EQX_ON_ERROR=nan` turns off;
equinox reads it once, at import), the plain `jit` path is used.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import os
import sys
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

from ..model.params import ALL_NAMES, Params
from ..runtime import default_cache_dir


@functools.cache
def _source_digest() -> str:
    root = Path(__file__).resolve().parents[1]  # the whole package
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _export_dir() -> Path | None:
    env = os.environ.get("LUGRE_JAX_CACHE")
    if env == "off":
        return None
    return Path(env or default_cache_dir()) / "exported"


def exportable() -> bool:
    """Whether traces here can be exported: equinox was imported with EQX_ON_ERROR=nan."""
    errors = sys.modules.get("equinox._config")
    return getattr(errors, "EQX_ON_ERROR", None) == "nan" and _export_dir() is not None


def _canonical(value):
    """A repr-able form of `value` that is equal for equal values: equinox's repr of a
    module leaves out the fields that are its defaults by identity, so an unpickled copy of
    the same settings (in a worker) would otherwise get another key."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = dataclasses.fields(value)
        return (type(value).__name__,) + tuple(
            (f.name, _canonical(getattr(value, f.name))) for f in fields
        )
    if isinstance(value, tuple | list):
        return tuple(_canonical(v) for v in value)
    return value


def _export_path(name: str, key) -> Path:
    text = repr((name, _canonical(key), jax.__version__, _source_digest()))
    digest = hashlib.sha256(text.encode()).hexdigest()[:32]
    return _export_dir() / f"{name}-{digest}.jaxexport"


def exported(name: str, fn: Callable, example, key) -> Callable:
    """`jit(fn)`, traced once per machine: loaded from the export cache when present.

    `example`: a pytree of `jax.ShapeDtypeStruct` (the one call signature); `key`: a
    hashable description of everything else the trace depends on.
    """
    if not exportable():
        return jax.jit(fn)
    path = _export_path(name, key)
    directory = path.parent
    try:
        if path.exists():
            exported_fn = jax.export.deserialize(bytearray(path.read_bytes()))
        else:
            exported_fn = jax.export.export(jax.jit(fn))(example)
            directory.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
            tmp.write_bytes(exported_fn.serialize())
            os.replace(tmp, path)
    except Exception:  # noqa: BLE001 - any export problem: fall back to tracing here
        return jax.jit(fn)
    return exported_fn.call


def _columns(shape) -> dict:
    return {name: jax.ShapeDtypeStruct(shape, np.float64) for name in ALL_NAMES}


def batch_solver_loaded(settings, size: int, sensitivity=None) -> bool:
    """Whether this process has `batch_solver(settings, size, sensitivity)` already."""
    return (settings, size, sensitivity) in _loaded_batch_solvers


_loaded_batch_solvers: set = set()  # the keys of `batch_solver`'s cache


@functools.cache
def batch_solver(settings, size: int, sensitivity=None):
    """A function of {name: (size,) float64 array} → metrics, compiled once per process.

    `sensitivity` is None or (metrics, wrt) for derivative columns.
    """

    def fn(columns: dict):
        from .member import run_member
        from .sensitivity import run_member_with_jacobian

        def one(p):
            if sensitivity is None:
                return run_member(p, settings)
            return run_member_with_jacobian(p, settings, *sensitivity)

        return jax.vmap(one)(Params(**columns))

    key = (settings, size, sensitivity)
    _loaded_batch_solvers.add(key)
    return exported("batch", fn, _columns((size,)), key)


@functools.cache
def member_simulator(settings):
    """A function of {name: float64 scalar} → (metrics, sampled trajectory) for one member."""

    def fn(columns: dict):
        from .member import simulate_traced

        return simulate_traced(Params(**columns), settings)

    return exported("member", fn, _columns(()), settings)
