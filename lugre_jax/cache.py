"""The cache directory (`runtime.cache_dir()`): what it holds, by source version, and its
bound.

Layout:
- `exported/NAME-TAG-KEY.jaxexport`: a traced solve (`compiled.py`), TAG the first 12 hex
  digits of the package source's digest (the source version that traced it), KEY the
  digest of its static arguments; `.jaxexport.lock` beside it (the turn to trace it), and
  `NAME-TAG-KEY-HOST.xla`, its executable compiled for a machine (HOST: CPU, XLA flags);
- `jit_NAME_TAG_KEY-HASH-cache`: XLA's persistent-cache entry of that export (written by
  JAX, named after the module: `compiled._compiled` names it after the export);
- `jit_OTHER-HASH-cache`: XLA's entries of plain `jax.jit` compiles (tests, a process
  whose traces cannot be exported): no version can be told from them ("unversioned");
- `samples/sobol-…-scipyV.npy`: Sobol points (`sweep/sampling.py`), valid for scipy V.

An entry is what one export brings (its export, lock, executables, XLA entries), or one
other file. The directory is kept at most `LUGRE_JAX_CACHE_MAX` bytes (default 2 GB) by
removing the entries used least recently (a load touches its export) after every entry a
process adds (`bound`), under a lock, so that two processes evicting at once both end with
the directory within the bound; an entry whose lock another process holds (tracing or
compiling it) is left alone. Every file is written by a rename (`runtime.write_atomic`;
JAX writes its own entries in place: `prune` removes one that does not decompress).
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import importlib.metadata
import os
import re
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

from .errors import InputError
from .runtime import cache_dir

MAX_VARIABLE = "LUGRE_JAX_CACHE_MAX"
DEFAULT_MAX = 2 * 10**9  # bytes; a solve's export, executable and XLA entry: about 4 MB
UNVERSIONED = "unversioned"
SAMPLES = "samples"
TEMPORARY = "temporary"
_LRU_LOCK = ".lru.lock"
_STALE_TEMPORARY = 3600.0  # s: a temporary file this old is a dead writer's, not a live one's
_UNITS = {"": 1, "k": 10**3, "m": 10**6, "g": 10**9, "t": 10**12}
_FILES = r"(?:\.jaxexport(?:\.lock)?|-[0-9a-f]{16}\.xla)$"  # an export, its lock, executables
_EXPORT = re.compile(r"^(?P<stem>[a-z]+-(?P<tag>[0-9a-f]{12})-[0-9a-f]{32})" + _FILES)
_XLA = re.compile(r"^jit_(?P<name>[a-z]+)_(?P<tag>[0-9a-f]{12})_(?P<key>[0-9a-f]{32})-.*-cache$")
_OLD_EXPORT = re.compile(r"^(?P<stem>[a-z]+-[0-9a-f]{32})" + _FILES)
_OLD_XLA = re.compile(r"^jit_(?P<name>[a-z]+)_(?P<key>[0-9a-f]{32})-.*-cache$")
OLDER = "older"  # exports named before versions were (of a source version long gone)


def parse_size(text: str) -> int | None:
    """`LUGRE_JAX_CACHE_MAX`'s value in bytes: `2G`, `500M`, `1.5GB`, `1000000` (powers of
    1000), `none` for no bound. Raises `InputError`, naming the variable."""
    value = text.strip().lower()
    if value in ("none", "unlimited"):
        return None
    match = re.fullmatch(r"(\d+(?:\.\d*)?)\s*([kmgt]?)b?", value)
    if not match:
        raise InputError(f"{MAX_VARIABLE}: '{text}' is not a size (e.g. 2G, 500M, 1000000, "
                         "none)")  # fmt: skip
    return int(float(match[1]) * _UNITS[match[2]])


def bound_bytes() -> int | None:
    """The most bytes the cache directory keeps (None: no bound)."""
    text = os.environ.get(MAX_VARIABLE)
    return DEFAULT_MAX if text is None or not text.strip() else parse_size(text)


def source_tag() -> str:
    """The installed source version, as export names carry it."""
    from .compiled import source_tag

    return source_tag()


@dataclasses.dataclass
class Entry:
    key: str  # the export's stem, or the file's name
    version: str  # a source tag, OLDER, UNVERSIONED, SAMPLES or TEMPORARY
    files: list[Path]
    size: int = 0
    used: float = 0.0  # the latest modification of its files (a load touches its export)

    @property
    def lock(self) -> Path | None:
        return next((f for f in self.files if f.name.endswith(".jaxexport.lock")), None)


def _stat(path: Path) -> os.stat_result | None:
    try:
        return path.stat()
    except OSError:  # removed meanwhile by another process
        return None


def _classify(path: Path, where: str) -> tuple[str, str]:
    """(the entry `path` belongs to, its version); `where`: the folder it is in."""
    name = path.name
    if ".tmp-" in name:
        return str(path), TEMPORARY
    if where == SAMPLES:
        return str(path), SAMPLES
    if where == "exported":
        if m := _EXPORT.match(name):
            return m["stem"], m["tag"]
        if m := _OLD_EXPORT.match(name):
            return m["stem"], OLDER
    elif m := _XLA.match(name):  # named after its export: the same entry
        return f"{m['name']}-{m['tag']}-{m['key']}", m["tag"]
    elif m := _OLD_XLA.match(name):
        return f"{m['name']}-{m['key']}", OLDER
    return str(path), UNVERSIONED


def entries(root: Path) -> list[Entry]:
    """Every entry of the cache directory `root`."""
    groups: dict[str, Entry] = {}
    for where in ("", "exported", SAMPLES):
        directory = root / where
        if not directory.is_dir():
            continue
        for path in directory.iterdir():
            if path.name == _LRU_LOCK or (stat := _stat(path)) is None or not path.is_file():
                continue
            key, version = _classify(path, where)
            entry = groups.setdefault(key, Entry(key, version, []))
            entry.files.append(path)
            entry.size += stat.st_size
            entry.used = max(entry.used, stat.st_mtime)
    return list(groups.values())


@contextlib.contextmanager
def _lru_lock(root: Path) -> Iterator[None]:
    """One process at a time evicts, clears or prunes (a short hold: stat and unlink)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / _LRU_LOCK, "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _remove(entry: Entry, *, force: bool = False) -> bool:
    """Remove `entry`'s files unless another process holds its lock (tracing or compiling
    it; `force`: all the same). Returns whether it was removed."""
    lock = entry.lock
    handle = None
    if lock is not None and not force:
        try:
            handle = open(lock, "a+")  # noqa: SIM115 - closed below
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            if handle is not None:
                handle.close()
            return False
    try:
        # The lock file last: a process that opens it meanwhile finds no export, and makes
        # the entry again under a lock of its own.
        for path in sorted(entry.files, key=lambda p: p == lock):
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
    finally:
        if handle is not None:
            handle.close()
    return True


def bound(root: Path | None = None, limit: int | None = -1) -> list[Entry]:
    """Remove the least recently used entries until `root` (the cache directory) holds at
    most `limit` bytes (default `bound_bytes()`); return those removed."""
    root = root if root is not None else cache_dir()
    limit = bound_bytes() if limit == -1 else limit
    if root is None or limit is None or not root.is_dir():
        return []
    removed = []
    with _lru_lock(root):
        found = entries(root)
        total = sum(e.size for e in found)
        for entry in sorted(found, key=lambda e: e.used):
            if total <= limit:
                break
            if _remove(entry):
                total -= entry.size
                removed.append(entry)
    return removed


def clear(root: Path) -> tuple[int, int]:
    """Remove everything the cache directory holds; return (entries, bytes) removed."""
    with _lru_lock(root):
        found = entries(root)
        for entry in found:
            _remove(entry, force=True)
    return len(found), sum(e.size for e in found)


def _damaged(entry: Entry) -> bool:
    """Whether an XLA entry of `entry` does not decompress (JAX writes them in place: a
    process that died or a disk that filled up mid-write leaves part of one, which JAX
    would warn of and compile around on every run, never replacing it)."""
    for path in entry.files:
        if not path.name.endswith("-cache"):
            continue
        try:
            data = path.read_bytes()
        except OSError:
            continue
        if data[:4] == b"\x28\xb5\x2f\xfd":  # zstd, JAX's choice where zstandard is there
            try:
                import zstandard
            except ImportError:
                continue
            try:
                zstandard.ZstdDecompressor().decompress(data)
            except zstandard.ZstdError:
                return True
            continue
        try:
            zlib.decompress(data)
        except zlib.error:
            return True
    return False


def prune(root: Path) -> list[Entry]:
    """Keep what the installed version uses: remove the exports (with their executables
    and XLA entries) of every other source version, Sobol points of another scipy, XLA
    entries that do not decompress and dead writers' temporary files; return them."""
    tag = source_tag()
    scipy = f"-scipy{importlib.metadata.version('scipy')}.npy"
    now = time.time()
    removed = []
    with _lru_lock(root):
        for entry in entries(root):
            stale = (
                (entry.version not in (tag, UNVERSIONED, SAMPLES, TEMPORARY))
                or (entry.version == SAMPLES and not entry.key.endswith(scipy))
                or (entry.version == TEMPORARY and now - entry.used > _STALE_TEMPORARY)
                or _damaged(entry)
            )
            if stale and _remove(entry):
                removed.append(entry)
    return removed


def summary(root: Path) -> dict:
    """What `lugre-jax cache info` shows: the size and entries by version."""
    tag = source_tag()
    by_version: dict[str, dict] = {}
    for entry in entries(root):
        row = by_version.setdefault(entry.version, {"entries": 0, "bytes": 0, "used": 0.0})
        row["entries"] += 1
        row["bytes"] += entry.size
        row["used"] = max(row["used"], entry.used)
    return {"path": str(root), "bytes": sum(r["bytes"] for r in by_version.values()),
            "bound": bound_bytes(), "installed": tag, "versions": by_version}  # fmt: skip


def human(n: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if n < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError
