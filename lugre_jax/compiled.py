"""Compile once per machine: traced solves exported to disk with `jax.export`.

A fresh process spends seconds tracing diffrax before XLA even starts, and the persistent
compilation cache only saves the XLA part. So the traced function is serialized next to
that cache; another process deserializes it (milliseconds) and gets the XLA executable
from the persistent cache, without importing diffrax at all. The key covers everything the
trace depends on: the function's name and its static arguments (the settings' structure,
shapes, the sensitivity request), the JAX version and this package's source; numbers
(t1, tolerances, gates) are inputs of the traced function, not part of the key. The files'
names, the source version they carry (`cache.source_tag`, so that `lugre-jax cache` can
tell what the installed version uses) and the directory's bound are `cache.py`'s.

Processes that need the same solve at once (a sweep's workers, Dask workers sharing the
cache directory) take turns on a file lock: the first traces, exports and compiles it,
the others then only load it. Where the export and its executable (below) are there
already, each process loads them without the lock. On a Dask cluster the exports are
shared through its scheduler too (`share_exports`): one worker of the cluster traces a
solve, every other one fetches it, and each machine compiles it once into its own cache.

The executable compiled from an export is saved next to it as well (`jax.experimental.
serialize_executable`), under a key of this machine's CPU and XLA flags: a process that
finds it loads it instead of lowering the export again (which imports `scipy.linalg` for
JAX's LAPACK kernels) and looking it up in the persistent cache, on the path of every
sweep's start (each worker loads its solve before its first member; `python -m
benchmarks.worker_start` times both). An executable that XLA's persistent cache hands
back serializes without its code, so only one that XLA compiled is saved: each export is
compiled under a module name of its own (never found in that cache under another
export's name), and an export whose executable file is gone is compiled once more under
another key.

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
from typing import Protocol

from . import cache
from .runtime import write_atomic


def equinox_checks_are_callbacks() -> bool:
    """Whether equinox's runtime checks (`eqx.error_if`) trace to host callbacks, which an
    export cannot hold: equinox reads `EQX_ON_ERROR` once, at import, so where it is
    imported its behaviour is asked (a traced check, public API only), and where it is not
    the variable is read as equinox will read it."""
    if "equinox" not in sys.modules:
        return os.environ.get("EQX_ON_ERROR", "raise") not in ("nan", "off")
    return _traced_check_has_callback()


@functools.cache  # equinox's setting cannot change after its import
def _traced_check_has_callback() -> bool:
    import equinox as eqx
    import jax

    jaxpr = jax.make_jaxpr(lambda x: eqx.error_if(x, x > 0, "probe"))(0.0)
    return "callback" in str(jaxpr)


def exportable() -> bool:
    """Whether traces here can be exported: equinox's checks are not callbacks (it was,
    or, not imported yet, will be imported with EQX_ON_ERROR=nan)."""
    return not equinox_checks_are_callbacks() and cache.export_dir() is not None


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


def export_path(name: str, key) -> Path | None:
    """Where the trace of `name` with static arguments `key` is exported (None: nowhere).
    Computed without importing JAX."""
    directory = cache.export_dir()
    if directory is None:
        return None
    text = repr((name, _canonical(key), importlib.metadata.version("jax"),
                 cache.source_digest()))  # fmt: skip
    return cache.export_file(directory, name, hashlib.sha256(text.encode()).hexdigest())


@contextlib.contextmanager
def _turn(path: Path):
    """Hold an exclusive lock on `path`'s lock file: one process at a time traces and
    compiles."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(cache.lock_file(path), "a+") as handle:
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


def _namedtuple_types(tree) -> set[type]:
    """The NamedTuple types in `tree` (nested tuples, lists and dicts): an exported
    function's arguments of these types need `register_namedtuples`."""
    found, todo = set(), [tree]
    while todo:
        node = todo.pop()
        if isinstance(node, tuple) and hasattr(type(node), "_fields"):
            found.add(type(node))
        if isinstance(node, tuple | list):
            todo.extend(node)
        elif isinstance(node, dict):
            todo.extend(node.values())
    return found


class SharedExports(Protocol):
    """Exports shared beyond this machine (a Dask cluster's scheduler): `lock(name)` is a
    context manager held by one process of the cluster at a time; `get(name)` the
    serialized export or None; `put(name, data)` shares one."""

    def lock(self, name: str): ...

    def get(self, name: str) -> bytes | None: ...

    def put(self, name: str, data: bytes) -> None: ...


_shared: SharedExports | None = None
# export name → "traced", "file" (this machine's export), "executable" (this machine's
# compiled executable of it) or "shared" (a cluster's scheduler)
origins: dict[str, str] = {}


def share_exports(shared: SharedExports | None) -> None:
    """Look for exports in `shared` before tracing, and share what is traced here."""
    global _shared
    _shared = shared


def _trace_or_fetch(build, example, path: Path):
    import jax

    def trace():
        return jax.export.export(jax.jit(build()))(*example).serialize()

    if _shared is None:
        origins[path.name] = "traced"
        return trace()
    with _shared.lock(path.name):
        data = _shared.get(path.name)
        if data is not None:
            origins[path.name] = "shared"
            return data
        data = trace()
        _shared.put(path.name, data)
        origins[path.name] = "traced"
        return data


def exported(name: str, build: Callable[[], Callable], example: tuple, key) -> Callable:
    """`build()` (the function to trace; called only where it must be traced) compiled for
    the call signature `example` (a tuple of the arguments as pytrees of
    `jax.ShapeDtypeStruct`), traced once per machine, or per cluster with
    `share_exports` (see the module docstring).

    `key`: a hashable description of everything else the trace depends on.
    """
    import jax

    if not exportable():
        return jax.jit(build())
    register_namedtuples(*_namedtuple_types(example))
    path = export_path(name, key)
    executable = _executable_path(path)
    try:
        # The common case, without waiting for the lock (other processes may be loading
        # too; both files are replaced atomically): the export and its executable exist.
        # Else again under the lock, which another process may have held to write them.
        if loaded := _load_saved(path, executable):
            return loaded
        with _turn(path):
            if loaded := _load_saved(path, executable):
                return loaded
            if path.exists():
                data = path.read_bytes()
                origin = "file"
            else:
                data = _trace_or_fetch(build, example, path)
                write_atomic(path, data)
                origin = None  # set by `_trace_or_fetch`
            traced = jax.export.deserialize(bytearray(data))
            if origin:
                origins.setdefault(path.name, origin)
            with _cache_hits() as hits:
                compiled = _compiled(traced, example, cache.xla_module_name(path))
            if hits:  # XLA's cached copy serializes without its code: compile it afresh
                with _cache_hits() as hits:
                    compiled = _compiled(traced, example, cache.xla_module_name(path),
                                         fresh=True)  # fmt: skip
            if not hits:
                _save_executable(executable, compiled, traced)
        _bound_cache()  # after the lock: its entry is one `cache.bound` may remove
        return compiled
    except Exception:  # noqa: BLE001 - any export problem: fall back to tracing here
        if os.environ.get("LUGRE_JAX_DEBUG_EXPORT"):
            raise
        return jax.jit(build())


@functools.cache
def _host_key() -> str:
    """What a compiled executable depends on beyond its export: jaxlib, the XLA flags and
    this CPU (XLA compiles for the host's instruction set: a cache directory shared by
    other machines must not hand their executables to this one)."""
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "flags")):
                cpu += line
            if line.strip() == "":  # the first processor is enough
                break
    text = repr((importlib.metadata.version("jaxlib"), os.environ.get("XLA_FLAGS", ""),
                 os.uname().machine, cpu))  # fmt: skip
    return hashlib.sha256(text.encode()).hexdigest()


def _executable_path(path: Path) -> Path:
    return cache.executable_file(path, _host_key())


@contextlib.contextmanager
def _cache_hits():
    """A list that collects XLA's persistent-cache hits while the block runs."""
    import jax

    hits = []

    def listen(event: str, **kwargs) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            hits.append(event)

    jax.monitoring.register_event_listener(listen)
    try:
        yield hits
    finally:
        jax.monitoring.unregister_event_listener(listen)


def _load_saved(path: Path, executable: Path):
    """The export at `path` as its saved `executable` (None: either file is missing, or
    the executable is not loadable here)."""
    if not (executable.exists() and path.exists()):
        return None
    with contextlib.suppress(OSError):  # its last use, for the cache's LRU bound (cache.py)
        os.utime(path)
    import jax
    from jax.experimental.serialize_executable import deserialize_and_load

    traced = jax.export.deserialize(bytearray(path.read_bytes()))
    try:
        loaded = deserialize_and_load(executable.read_bytes(), traced.in_tree, traced.out_tree)
    except Exception:  # noqa: BLE001 - a stale or damaged file: compile instead
        return None
    origins.setdefault(path.name, "executable")
    return loaded


def _bound_cache() -> None:
    """Keep the cache directory within its bound, now that an entry was added (best
    effort: a cache; `LUGRE_JAX_CACHE_MAX` was checked by the command that started)."""
    with contextlib.suppress(Exception):
        cache.bound()


def _save_executable(path: Path, compiled, traced) -> None:
    """Save `compiled` for the next process (best effort: a cache, not a result)."""
    from jax.experimental.serialize_executable import serialize

    try:
        payload, in_tree, out_tree = serialize(compiled)
        if in_tree == traced.in_tree and out_tree == traced.out_tree:
            write_atomic(path, payload)
    except Exception:  # noqa: BLE001 - e.g. a backend that cannot serialize
        pass


# XLA's default, given explicitly: another key in XLA's persistent cache, so that an export
# whose executable file is gone is compiled again (the cache's copy serializes without its
# code) rather than found there.
_FRESH = {"xla_cpu_enable_fast_math": False}


def _compiled(traced, example, name: str, *, fresh: bool = False):
    """The executable of `traced`, compiled here under the lock: found in XLA's persistent
    cache, or compiled once and cached there for the processes waiting on the lock.

    The XLA module is named after the export (`name`, `cache.xla_module_name`): XLA's
    cache key covers the module's text, name included, so a new export is compiled, never
    handed a copy from that cache compiled for an earlier export of the same program,
    whose serialization would lack its code. `fresh`: under another key again (`_FRESH`)."""
    import jax

    def call(*args):
        return traced.call(*args)

    call.__name__ = call.__qualname__ = name
    return jax.jit(call).lower(*example).compile(_FRESH if fresh else None)
