"""Compile once per machine: traced solves exported to disk with `jax.export`.

A fresh process spends seconds tracing diffrax before XLA even starts, and the persistent
compilation cache only saves the XLA part. So the traced function is serialized next to
that cache; another process deserializes it (milliseconds) and gets the XLA executable
from the persistent cache, without importing diffrax at all. The key covers everything the
trace depends on: the function's name and its static arguments (the settings' structure,
shapes, the sensitivity request), the JAX version and this package's source; numbers
(t1, tolerances, gates) are inputs of the traced function, not part of the key.

Processes that need the same solve at once (a sweep's workers, Dask workers sharing the
cache directory) take turns on a file lock: the first traces, exports and compiles it,
the others then only load it. The compiled executable itself is saved beside the export
(`jax.experimental.serialize_executable`) and loaded directly where it was built for the
same machine: 0.2-0.3 s, against 0.5 s to lower the export and find it in XLA's cache.

Where export is not possible (callbacks from equinox's runtime checks, which
`EQX_ON_ERROR=nan` turns off; equinox reads it once, at import), the plain `jit` path is
used.
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import functools
import hashlib
import importlib.metadata
import os
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .model.names import ALL_NAMES
from .runtime import cache_dir


@functools.cache
def _source_digest() -> str:
    root = Path(__file__).resolve().parent  # the whole package
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def _export_dir() -> Path | None:
    root = cache_dir()
    return None if root is None else root / "exported"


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


def _machine() -> str:
    """What a serialized executable is specific to: the CPU and the XLA flags."""
    import platform

    cpu = ""
    try:
        cpu = next((line for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("flags")), "")  # fmt: skip
    except OSError:
        pass
    return repr((platform.machine(), cpu, os.environ.get("XLA_FLAGS", "")))


def export_path(name: str, key) -> Path | None:
    """Where the trace of `name` with static arguments `key` is exported (None: nowhere).
    Computed without importing JAX."""
    directory = _export_dir()
    if directory is None:
        return None
    text = repr((name, _canonical(key), importlib.metadata.version("jax"), _source_digest()))
    return directory / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:32]}.jaxexport"


@contextlib.contextmanager
def _turn(path: Path):
    """Hold an exclusive lock on `path`.lock: one process at a time traces and compiles."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


_registered: set[type] = set()


def register_namedtuples(*types: type) -> None:
    """Let `jax.export` serialize these NamedTuples (arguments or results of exported
    functions); needed by the process that exports and by every one that loads."""
    import jax

    for cls in types:
        if cls not in _registered:
            jax.export.register_namedtuple_serialization(
                cls, serialized_name=f"{cls.__module__}.{cls.__qualname__}"
            )
            _registered.add(cls)


def exported(name: str, build: Callable[[], Callable], example: tuple, key) -> Callable:
    """`build()` (the function to trace; called only where it must be traced) compiled for
    the call signature `example` (a tuple of the arguments as pytrees of
    `jax.ShapeDtypeStruct`), traced once per machine (see the module docstring).

    `key`: a hashable description of everything else the trace depends on.
    """
    import jax

    if not exportable():
        return jax.jit(build())
    from .solver.settings import Numbers

    register_namedtuples(Numbers)
    path = export_path(name, key)
    try:
        with _turn(path):
            if path.exists():
                traced = jax.export.deserialize(bytearray(path.read_bytes()))
            else:
                traced = jax.export.export(jax.jit(build()))(*example)
                tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
                tmp.write_bytes(traced.serialize())
                os.replace(tmp, path)
            return _compiled(traced, example, path)
    except Exception:  # noqa: BLE001 - any export problem: fall back to tracing here
        if os.environ.get("LUGRE_JAX_DEBUG_EXPORT"):
            raise
        return jax.jit(build())


def _compiled(traced, example, path: Path):
    """The executable of `traced`: loaded as saved for this machine, or compiled (here,
    under the lock: from XLA's persistent cache, or compiled once) and saved."""
    import pickle

    import jax
    from jax.experimental import serialize_executable

    digest = hashlib.sha256(_machine().encode()).hexdigest()[:16]
    saved = path.with_name(f"{path.stem}-{digest}.executable")
    if saved.exists():
        try:
            return serialize_executable.deserialize_and_load(*pickle.loads(saved.read_bytes()))
        except Exception:  # noqa: BLE001 - another jaxlib or CPU after all: compile instead
            pass
    executable = jax.jit(traced.call).lower(*example).compile()
    tmp = saved.with_name(f".{saved.name}.tmp-{os.getpid()}")
    tmp.write_bytes(pickle.dumps(serialize_executable.serialize(executable)))
    os.replace(tmp, saved)
    return executable


def columns_example(shape) -> dict:
    """The signature of a {parameter name: float64 array of `shape`} argument."""
    import jax

    return {name: jax.ShapeDtypeStruct(shape, np.float64) for name in ALL_NAMES}
