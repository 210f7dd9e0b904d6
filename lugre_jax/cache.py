"""The cache directory (`runtime.cache_dir()`): what it holds, by source version, and its
bound.

Layout (this module owns it: `compiled.py` names its files with the functions below, and
the regular expressions that read them back are built from the same parts):
- `exported/NAME-TAG-KEY.jaxexport`: a traced solve (`compiled.py`), TAG the first 12 hex
  digits of the package source's digest (`source_tag`: the source version that traced
  it), KEY 32 of the digest of its static arguments (`export_file`); `.jaxexport.lock`
  beside it (the turn to trace it, `lock_file`), and `NAME-TAG-KEY-HOST.xla`, its
  executable compiled for a machine (HOST: 16 of a digest of its CPU and XLA flags,
  `executable_file`);
- `jit_NAME_TAG_KEY-HASH-cache`: XLA's persistent-cache entry of that export (written by
  JAX, named after the module: `compiled.py` names the module `xla_module_name(export)`);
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
import functools
import hashlib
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
EXPORTED = "exported"  # the folder of exports, their locks and executables
_SUFFIX, _LOCK, _EXECUTABLE = ".jaxexport", ".jaxexport.lock", ".xla"
_TAG, _KEY, _HOST = 12, 32, 16  # hex digits of the source tag, the key and the host
_FILES = (rf"(?:{re.escape(_SUFFIX)}(?:\.lock)?|-[0-9a-f]{{{_HOST}}}{re.escape(_EXECUTABLE)})$")
_EXPORT = re.compile(rf"^(?P<stem>[a-z]+-(?P<tag>[0-9a-f]{{{_TAG}}})-[0-9a-f]{{{_KEY}}})" + _FILES)
_XLA = re.compile(rf"^jit_(?P<name>[a-z]+)_(?P<tag>[0-9a-f]{{{_TAG}}})_(?P<key>[0-9a-f]{{{_KEY}}})"
                  r"-.*-cache$")
_OLD_EXPORT = re.compile(rf"^(?P<stem>[a-z]+-[0-9a-f]{{{_KEY}}})" + _FILES)
_OLD_XLA = re.compile(rf"^jit_(?P<name>[a-z]+)_(?P<key>[0-9a-f]{{{_KEY}}})-.*-cache$")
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


@functools.cache
def source_digest() -> str:
    """The digest of the package's source (every module): part of every export's key."""
    root = Path(__file__).resolve().parent  # the whole package
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(path.read_bytes())
    return digest.hexdigest()


def source_tag() -> str:
    """The installed source version, as export names carry it: `lugre-jax cache` tells
    the versions apart."""
    return source_digest()[:_TAG]


def export_dir(root: Path | None = None) -> Path | None:
    """The folder of the exports in the cache directory `root` (default
    `runtime.cache_dir()`; None: no cache)."""
    root = cache_dir() if root is None else root
    return None if root is None else root / EXPORTED


def export_file(directory: Path, name: str, key_digest: str) -> Path:
    """The export of the solve `name` whose static arguments have the (hex) digest
    `key_digest`, traced by the installed source version, in `directory`."""
    return directory / f"{name}-{source_tag()}-{key_digest[:_KEY]}{_SUFFIX}"


def lock_file(export: Path) -> Path:
    """The lock held by the process that traces and compiles `export`."""
    return export.with_name(export.name.removesuffix(_SUFFIX) + _LOCK)


def executable_file(export: Path, host_digest: str) -> Path:
    """`export`'s executable compiled for a host of (hex) digest `host_digest`."""
    return export.with_name(f"{export.stem}-{host_digest[:_HOST]}{_EXECUTABLE}")


def xla_module_name(export: Path) -> str:
    """The XLA module `export` is compiled as: JAX names its persistent-cache entry
    `jit_` + this, which `entries` reads back as part of the export's entry."""
    return export.stem.replace("-", "_")


def locks(directory: Path, tag: str) -> Iterator[Path]:
    """The lock files of the exports of source version `tag` in `directory`."""
    return directory.glob(f"*-{tag}-*{_LOCK}")


@dataclasses.dataclass
class Entry:
    key: str  # the export's stem, or the file's name
    version: str  # a source tag, OLDER, UNVERSIONED, SAMPLES or TEMPORARY
    files: list[Path]
    size: int = 0
    used: float = 0.0  # the latest modification of its files (a load touches its export)

    @property
    def lock(self) -> Path | None:
        return next((f for f in self.files if f.name.endswith(_LOCK)), None)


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
    if where == EXPORTED:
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
    for where in ("", EXPORTED, SAMPLES):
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
