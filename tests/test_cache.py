"""The cache directory: entries by source version, `lugre-jax cache info|clear|prune`, and
its least-recently-used bound, also with two processes adding entries at once."""

import fcntl
import os
import subprocess
import sys
import time
import zlib
from pathlib import Path

import jax
import pytest

from lugre_jax import cache, cli
from lugre_jax.cache import source_tag

OTHER = "0123456789ab"  # another source version's tag
KEY = "f" * 32
HOST = "e" * 16


def _file(path: Path, size: int, age: float = 0.0, data: bytes | None = None) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data if data is not None else b"x" * size)
    when = time.time() - age
    os.utime(path, (when, when))
    return path


def _export(root: Path, tag: str, key: str, size: int = 1000, age: float = 0.0) -> str:
    """The files one export brings: export, lock, executable, XLA entry."""
    stem = f"slots-{tag}-{key}"
    _file(root / "exported" / f"{stem}.jaxexport", size, age)
    _file(root / "exported" / f"{stem}.jaxexport.lock", 0, age)
    _file(root / "exported" / f"{stem}-{HOST}.xla", size, age)
    _file(root / f"jit_slots_{tag}_{key}-{'a' * 64}-cache", 0, age, zlib.compress(b"x" * size))
    return stem


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("LUGRE_JAX_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv(cache.MAX_VARIABLE, raising=False)
    return tmp_path / "cache"


def test_sizes_parse_and_a_bad_one_is_refused(monkeypatch, capsys):
    assert cache.parse_size("2G") == 2 * 10**9 == cache.DEFAULT_MAX
    assert cache.parse_size("500M") == cache.parse_size("500 MB") == 5 * 10**8
    assert cache.parse_size("1.5g") == 1_500_000_000 and cache.parse_size("1000") == 1000
    assert cache.parse_size("none") is None
    monkeypatch.setenv(cache.MAX_VARIABLE, "2X")
    assert cli.main(["cache", "info"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and cache.MAX_VARIABLE in err[0] and "'2X'" in err[0]


def test_info_groups_entries_by_version(root, capsys):
    mine = _export(root, source_tag(), KEY)
    _export(root, OTHER, KEY)
    _file(root / ("jit_run-" + "b" * 64 + "-cache"), 10)  # a plain jit compile
    _file(root / "samples" / "sobol-d3-seed0-1024-scipy0.1.npy", 10)
    found = {e.key: e for e in cache.entries(root)}
    assert found[mine].version == source_tag() and len(found[mine].files) == 4
    assert found[mine].size == 2000 + len(zlib.compress(b"x" * 1000))
    assert {e.version for e in found.values()} == {source_tag(), OTHER, cache.UNVERSIONED,
                                                   cache.SAMPLES}  # fmt: skip
    assert cli.main(["cache", "info"]) == 0
    out = capsys.readouterr().out
    assert str(root) in out and "bound 2.0 GB" in out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines()[2:]}
    assert rows[source_tag()][0] == "1" and "(the installed version)" in out
    assert rows[OTHER][0] == "1" and rows[cache.UNVERSIONED][0] == "1"


def test_prune_keeps_what_the_installed_version_uses(root, capsys):
    import importlib.metadata

    mine = _export(root, source_tag(), KEY)
    _export(root, OTHER, KEY)
    _export(root, source_tag(), "d" * 32)
    damaged = root / f"jit_slots_{source_tag()}_{'d' * 32}-{'a' * 64}-cache"
    data = zlib.compress(os.urandom(1000))
    damaged.write_bytes(data[: len(data) // 2])  # a write cut short
    scipy = importlib.metadata.version("scipy")
    kept_points = _file(root / "samples" / f"sobol-d3-seed0-1024-scipy{scipy}.npy", 10)
    _file(root / "samples" / "sobol-d3-seed0-1024-scipy0.1.npy", 10)
    _file(root / "exported" / f".{mine}.jaxexport.tmp-1-2", 10, age=2 * 3600)  # a dead writer's
    fresh_tmp = _file(root / "exported" / f".{mine}.jaxexport.tmp-3-4", 10)  # a live one's
    plain = _file(root / ("jit_run-" + "b" * 64 + "-cache"), 0, data=zlib.compress(b"x"))
    assert cli.main(["cache", "prune"]) == 0
    assert "removed 4 entries" in capsys.readouterr().out  # other, damaged, scipy 0.1, dead
    assert {e.key for e in cache.entries(root)} == {mine, str(kept_points), str(fresh_tmp),
                                                    str(plain)}  # fmt: skip
    assert cli.main(["cache", "clear"]) == 0
    assert "removed 4 entries" in capsys.readouterr().out
    assert cache.entries(root) == []


def test_bound_removes_the_least_recently_used_first(root):
    old = _export(root, source_tag(), "1" * 32, age=300)
    busy = _export(root, source_tag(), "2" * 32, age=200)
    recent = _export(root, source_tag(), "3" * 32, age=100)
    newest = _export(root, source_tag(), "4" * 32, age=0)
    size = {e.key: e.size for e in cache.entries(root)}[old]
    # Another process holds `busy`'s lock (tracing or compiling it): it is left alone.
    with open(root / "exported" / f"slots-{source_tag()}-{'2' * 32}.jaxexport.lock") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        removed = cache.bound(root, limit=2 * size)
    assert [e.key for e in removed] == [old, recent]
    assert {e.key for e in cache.entries(root)} == {busy, newest}
    assert sum(e.size for e in cache.entries(root)) <= 2 * size
    assert cache.bound(root, limit=None) == []  # no bound


_STEADY = """
import sys
from lugre_jax import cli
for friction in ("lugre", "coulomb", "stribeck", "dahl"):
    assert cli.main(["steady", "--friction", friction, "--json", *sys.argv[1:]]) == 0
"""


def test_two_processes_adding_entries_stay_within_the_bound(root, tmp_path):
    # Each process adds four solves (an export, its executable, XLA's entry: 0.35-5.3 MB
    # each, those with the plateau's stability the largest); the bound holds about three.
    limit = 12_000_000
    env = dict(os.environ, LUGRE_JAX_CACHE=str(root), **{cache.MAX_VARIABLE: str(limit)})
    procs = [subprocess.Popen([sys.executable, "-c", _STEADY, *extra], env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for extra in ([], ["--all"])]  # fmt: skip
    for proc in procs:
        out, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err
        assert "Error reading persistent compilation cache" not in err
    found = cache.entries(root)
    total = sum(e.size for e in found)
    assert total <= limit, [(e.key, e.size) for e in found]
    assert 1 <= len([e for e in found if e.version == source_tag()]) < 8  # some were removed
    # No entry is corrupt: every export deserializes, every XLA entry decompresses.
    for entry in found:
        assert entry.version in (source_tag(), cache.UNVERSIONED, cache.SAMPLES), entry
        for path in entry.files:
            if path.suffix == ".jaxexport":
                jax.export.deserialize(bytearray(path.read_bytes()))
            elif path.name.endswith("-cache"):
                zlib.decompress(path.read_bytes())
    assert not any(e.version == cache.TEMPORARY for e in found)
