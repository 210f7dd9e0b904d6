"""Process-wide set-up for entry points: float64, the persistent compilation cache, and
the environment of a process that solves (set before JAX and equinox are imported)."""

from __future__ import annotations

import contextlib
import os
import threading
import warnings
from collections.abc import Iterator
from pathlib import Path

# One XLA thread per solving process: the solve is a sequential while loop, and two
# processes on two cores would otherwise contend for each other's thread pools.
SOLVER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "lugre_jax" / "jax_cache"


def cache_dir() -> Path | None:
    """Where compiled solves are cached: `$LUGRE_JAX_CACHE` (`off`: nowhere), else
    `~/.cache/lugre_jax/jax_cache`."""
    env = os.environ.get("LUGRE_JAX_CACHE")
    if env == "off":
        return None
    return Path(env) if env else default_cache_dir()


@contextlib.contextmanager
def atomic_path(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside `path`; once the block has written it, fsync it and
    rename it over `path`, then fsync the directory: a reader (another process of the
    cache, a `--resume` after a power loss) sees the old file or the whole new one, never
    part of it. On any failure (a full disk) the temporary file is removed."""
    # pid and thread: two threads of one process (a sweep's preload and its workers'
    # readers) may write the same name at once.
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        yield tmp
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def _fsync_dir(directory: Path) -> None:
    """Make a rename in `directory` durable (best effort: some filesystems refuse it)."""
    with contextlib.suppress(OSError):
        fd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def write_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically and durably (`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


# "0" leaves a Dask worker unpinned (`lugre-jax worker --no-pin`; `execution/dask_preload.py`).
PIN_VARIABLE = "LUGRE_JAX_PIN"


def worker_environment() -> dict[str, str]:
    """The environment of a process that solves, needed before anything is imported there:

    - one XLA thread (`SOLVER_XLA_FLAGS`), added to flags already set, never repeated (the
      same flags give the processes of a sweep the same persistent-cache keys);
    - equinox's runtime checks as NaN: a failure inside a member's solve becomes NaN and
      its status instead of an exception that takes its neighbours down, and the traced
      solve can be exported (`compiled.py`). Equinox reads `EQX_ON_ERROR` once, at import.
    """
    flags = os.environ.get("XLA_FLAGS", "").split()
    named = {flag.split("=")[0] for flag in flags}
    flags += [flag for flag in SOLVER_XLA_FLAGS.split() if flag.split("=")[0] not in named]
    return {"XLA_FLAGS": " ".join(flags), "EQX_ON_ERROR": os.environ.get("EQX_ON_ERROR", "nan")}


# Whether `configure` has run in this process, and the lock `configure_once` holds:
# the Python API may configure from a sweep's background thread while its caller waits.
_configured = False
_configure_lock = threading.Lock()


def configure_once() -> None:
    """`configure()`, unless it has been called in this process already: what the Python
    API's functions (`lugre_jax.run_sweep`, `lugre_jax.design`) call, so that a notebook
    need not."""
    with _configure_lock:
        if not _configured:
            configure()


def configure(cache_dir_override: str | os.PathLike | None = None, *, cache: bool = True,
              solver_environment: bool = True) -> None:  # fmt: skip
    """Enable float64 and (unless `cache=False`) JAX's persistent compilation cache.

    The cache directory is `$LUGRE_JAX_CACHE`, else `cache_dir_override`, else
    `~/.cache/lugre_jax/jax_cache`; `LUGRE_JAX_CACHE=off` disables it.

    `solver_environment`: called before JAX and equinox are imported, also set the
    environment the CLI's solving commands have (`worker_environment`), so that
    `lj.simulate` loads the solves the CLI exported and compiled instead of tracing them
    again (`benchmarks/api_vs_cli.py`); later, it can no longer take effect and is left.
    """
    import sys

    if solver_environment and not {"jax", "equinox"} & set(sys.modules):
        os.environ.update(worker_environment())
    import jax

    global _configured
    jax.config.update("jax_enable_x64", True)
    _configured = True
    env = os.environ.get("LUGRE_JAX_CACHE")
    if env == "off" or not cache:
        return
    path = Path(env or cache_dir_override or default_cache_dir())
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # A cache entry that cannot be written (a full disk) only costs the next process a
    # compile; JAX's warning of it would stand beside the one line of a failed sweep.
    warnings.filterwarnings("ignore", message="Error writing persistent compilation cache")
    # Cache every compilation that takes noticeable time (the default skips < 1 s ones).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.1)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
