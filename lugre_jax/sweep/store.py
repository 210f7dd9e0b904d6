"""A sweep's output directory: written as members finish, safe to interrupt, one sweep at
a time.

Layout of DIR:
- `.lock`: held (an OS lock, `fcntl`) while a sweep runs in DIR; it holds the process id.
  A second run gets "DIR is in use by process N"; a lock left by a dead process is free.
- `manifest.json`: the config's hash and size, written first; `--resume` checks it.
- `parts/<pass>-<n>.parquet`: the members finished in one call of a worker (with their
  varied parameters), each file written to a temporary name, fsync-ed, then renamed: a
  file is either complete or absent, whatever interrupts the run. A part that cannot be
  read all the same (a crash of the machine, a user's edit) is renamed `*.damaged` on
  `--resume` and its members are solved again (`assemble.set_aside_damaged`). A write the
  disk refuses is `WriteFailed`, naming the file.
- at the end, `results.parquet` (one row per member, in member order) or, for a table
  too large for one file in memory, `results/`: a partitioned parquet dataset that
  pandas, pyarrow and Dask read as one table (`pd.read_parquet("DIR/results")`);
- `run.json`, `plots/`, `global_sensitivity.json` (when asked for);
- `trajectories/`: the saved trajectories, where `[output]` asks for them (one file per
  part, of the same name: `trajectories.py`); a damaged one is set aside on `--resume`
  with its part, and its members are solved again.

Every file is checked where it is read: a reader names a damaged one (`DamagedFile`,
exit code 2), never a parser's traceback.

Parts are written with pyarrow directly: this process needs neither pandas nor JAX until
the table is assembled.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import UsageError
from ..paths import output_dir_problem
from ..runtime import atomic_path, write_atomic

PASSES = ("main", "retry")  # a member's row from a later pass replaces its earlier one
GLOBAL_SENSITIVITY = "global_sensitivity.json"  # Sobol/Morris indices, where asked for


class StoreError(UsageError):
    """The output directory cannot be used as asked (exit code 2)."""


class DamagedFile(UsageError, ValueError):
    """A file of a sweep's DIR cannot be read (cut short, emptied, overwritten, deleted, a
    directory in its place): named, with how to rebuild it (exit code 2)."""


RESUME_HINT = "`lugre-jax sweep CONFIG --out {root} --resume` (resume=True) solves it again"


def damaged(path: Path, reason: str, root: Path | None = None) -> DamagedFile:
    """`DamagedFile` naming `path` and `reason`; with how to rebuild it from `root`."""
    hint = f"; {RESUME_HINT.format(root=root)}" if root is not None else ""
    return DamagedFile(f"{path}: {reason}{hint}")


def read_json(path: Path, root: Path | None = None) -> dict[str, Any]:
    """The JSON object in `path`, or `DamagedFile` naming it (`root`: the sweep to resume
    to rebuild it). A missing file is `FileNotFoundError`, for the caller to word."""
    if not os.path.lexists(path):
        raise FileNotFoundError(f"{path} not found")
    try:
        data = json.loads(path.read_text())
    except IsADirectoryError:
        raise damaged(path, "damaged: a directory, not a JSON file", root) from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise damaged(path, f"damaged, not a readable JSON file ({reason})", root) from None
    if not isinstance(data, dict):
        raise damaged(path, "damaged, not a JSON object", root)
    return data


class WriteFailed(Exception):
    """A file of DIR could not be written (a full disk, a file-size limit, a lost mount):
    what was saved before stays, and `--resume` continues (exit code 1)."""


def write_failure(path: Path, exc: OSError) -> WriteFailed:
    """`exc`, raised writing `path`, as one line naming its directory and the error."""
    reason = f"[Errno {exc.errno}] {os.strerror(exc.errno)}" if exc.errno else str(exc)
    return WriteFailed(f"{path.parent}: cannot write {path.name}: {reason}")


@contextlib.contextmanager
def writing(path: Path) -> Iterator[None]:
    """Turn an OSError of the block, which writes `path`, into `WriteFailed`."""
    try:
        yield
    except OSError as exc:
        raise write_failure(path, exc) from exc


def atomic_write_json(path: Path, data: dict[str, Any]) -> None:
    with writing(path):
        write_atomic(path, (json.dumps(data, indent=2, default=str) + "\n").encode())


def write_table(path: Path, columns: dict[str, np.ndarray]) -> None:
    """`columns` as one parquet file, atomically (pyarrow, no pandas)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    with writing(path), atomic_path(path) as tmp:
        pq.write_table(pa.table(columns), tmp)


def read_checked(path: Path, *, footer: bool = False,
                 columns: list[str] | None = None) -> tuple[Any, str | None]:  # fmt: skip
    """(the parquet file `path` as a pyarrow table, None), or (None, why it cannot be read,
    in a few words). `footer`: read its metadata only (enough for a truncated file or one
    that is not parquet), not every page; `columns`: read only those."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    if not os.path.lexists(path):
        return None, "missing"
    try:
        return (pq.read_metadata(path) if footer else pq.read_table(path, columns=columns)), None
    except (OSError, pa.ArrowException) as exc:  # ArrowInvalid: no parquet magic bytes, ...
        return None, f"damaged, not a readable parquet file ({str(exc).splitlines()[0]})"


# A damaged part is renamed to end in this: out of the parts' glob, kept for a look.
DAMAGED = ".damaged"


def check_target(root: Path) -> None:
    """Refuse an output path that cannot be a sweep directory, before any work."""
    if os.path.lexists(root) and not root.is_dir():
        raise StoreError(f"{root} exists and is not a directory; choose another {{out}}")
    if problem := output_dir_problem(root):
        raise StoreError(f"{root}: {problem}")


# What a sweep and its report draw: a directory holding only these folders (the main job's
# figure and report, kept in the repository without its table), and the lock file of an
# ended sweep, takes a new sweep, which draws them again.
FIGURE_DIRS = ("plots", "report")


class SweepStore:
    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.parts_dir = self.root / "parts"
        self.manifest_path = self.root / "manifest.json"
        self.results_path = self.root / "results.parquet"
        self.dataset_dir = self.root / "results"
        self.run_path = self.root / "run.json"
        self.global_path = self.root / GLOBAL_SENSITIVITY
        self.plots_dir = self.root / "plots"
        self.trajectories_dir = self.root / "trajectories"  # `trajectories.py`
        self.lock_path = self.root / ".lock"
        self._lock = None
        self._counts: dict[str, int] = {}

    # --- before any work ------------------------------------------------------------------

    def check(self, sha256: str, members: int, *, resume: bool, replace: bool = False) -> bool:
        """Refuse to mix results: a used DIR needs `--resume` and the same config, or
        `replace`, which lets a new sweep take the place of the one DIR holds (with
        `resume` too: only where that one is of another config). Returns whether DIR's
        sweep is to be discarded (`discard`, once DIR is locked)."""
        check_target(self.root)
        used = self.manifest_path.exists() or self.parts_dir.exists()
        if resume and used and self._same_config(sha256, members, replace):
            return False
        if replace and used:
            self._check_only_own_files()
            return True
        if not resume and used:
            raise StoreError(
                f"{self.root} already holds a sweep; use {{resume}} to continue it, "
                "{replace} to start it over, or choose another {out}"
            )
        if not resume:
            self._check_only_own_files(own=())
            return False
        if not self.manifest_path.exists():
            raise StoreError(f"nothing to resume in {self.root} (no manifest.json)")
        manifest = self.manifest()
        raise StoreError(
            f"{self.root} holds a sweep of a different config "
            f"(sha256 {manifest.get('config_sha256', '?')[:12]}…); {{resume}} needs the "
            "same config ({replace} starts it over)"
        )

    def manifest(self) -> dict[str, Any]:
        """DIR's manifest.json; `DamagedFile` where it cannot be read: it alone says which
        config the parts are of, so a damaged one is not guessed at (`replace` starts
        over)."""
        try:
            return read_json(self.manifest_path)
        except DamagedFile as exc:
            raise DamagedFile(f"{exc}; its sweep can only be started over (--replace, "
                              "replace=True)") from None  # fmt: skip

    def _same_config(self, sha256: str, members: int, replace: bool) -> bool:
        if not os.path.lexists(self.manifest_path):
            return False
        try:
            manifest = self.manifest()
        except DamagedFile:
            if replace:  # taken as of another config: replaced
                return False
            raise
        return manifest.get("config_sha256") == sha256 and manifest.get("members") == members

    def _own_files(self) -> tuple[Path, ...]:
        """What a sweep writes in DIR besides the figure folders and the lock."""
        return (self.manifest_path, self.parts_dir, self.results_path, self.dataset_dir,
                self.run_path, self.global_path, self.trajectories_dir)  # fmt: skip

    def _check_only_own_files(self, own: tuple[Path, ...] | None = None) -> None:
        """Refuse a DIR that holds anything but a sweep's own files (`own`, and those of
        them set aside as damaged), its figure folders and its lock: nothing of anyone
        else's is overwritten or removed."""
        own = self._own_files() if own is None else own
        set_aside = tuple(p.name + DAMAGED for p in own)
        if self.root.exists() and any(
            entry not in own and entry != self.lock_path
            and not (entry.is_dir() and entry.name in FIGURE_DIRS)
            and not entry.name.startswith(set_aside)
            for entry in self.root.iterdir()
        ):  # fmt: skip
            raise StoreError(f"{self.root} exists and is not empty; choose another {{out}}")

    def discard(self) -> None:
        """Remove the sweep DIR holds (its table, parts, manifest, run.json, and its report,
        which describes that table), under the lock; `plots/` is drawn again by the new
        sweep."""
        import shutil

        assert self._lock is not None, "discard needs the lock"
        for path in (*self._own_files(), self.root / "report"):
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink(missing_ok=True)

    def lock(self) -> None:
        """Take DIR for this process (see the module docstring)."""
        with writing(self.lock_path):
            self.root.mkdir(parents=True, exist_ok=True)
        handle = open(self.lock_path, "a+")  # noqa: SIM115 - held until `release`
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                handle.close()
                raise
            handle.seek(0)
            holder = handle.read().strip() or "?"
            handle.close()
            raise StoreError(f"{self.root} is in use by process {holder}") from None
        self._lock = handle
        try:
            with writing(self.lock_path):  # the holder's pid, for a second run's message
                handle.seek(0)
                handle.truncate()
                handle.write(str(os.getpid()))
                handle.flush()
        except WriteFailed:
            self.release()
            raise

    def release(self) -> None:
        if self._lock is not None:
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def create(self, manifest: dict[str, Any]) -> None:
        with writing(self.parts_dir):
            self.parts_dir.mkdir(parents=True, exist_ok=True)
        if not self.manifest_path.exists():
            atomic_write_json(self.manifest_path, manifest)

    # --- while the sweep runs -------------------------------------------------------------

    def part_files(self, pass_name: str | None = None) -> list[Path]:
        if not self.parts_dir.exists():
            return []
        pattern = f"{pass_name}-*.parquet" if pass_name else "*.parquet"
        return sorted(self.parts_dir.glob(pattern))

    def done(self, members: int, pass_name: str = "main") -> np.ndarray:
        """A (members,) bool mask of the members with a saved row in `pass_name` (in a part
        that can be read: the others are set aside on `--resume`)."""
        mask = np.zeros(members, bool)
        for path in self.part_files(pass_name):
            table, reason = read_checked(path, columns=["member"])
            if reason is None:
                member = table["member"].to_numpy()
                mask[member[(member >= 0) & (member < members)]] = True
        return mask

    def set_aside(self, path: Path) -> Path:
        """Rename the damaged part `path` out of the parts (`DAMAGED`): its members count
        as not done, and are solved again."""
        target = path.with_name(path.name + DAMAGED)
        n = 0
        while target.exists():
            n += 1
            target = path.with_name(f"{path.name}{DAMAGED}-{n}")
        with writing(target):
            os.replace(path, target)
        return target

    def unreadable_table(self) -> tuple[Path, str] | None:
        """The first file of the finished table (`results.parquet`, or `results/`'s
        parts) that cannot be read, and why (None: all can)."""
        files = [self.results_path] if self.results_path.exists() else []
        if self.dataset_dir.is_dir():
            files += sorted(self.dataset_dir.glob("*.parquet"))
        for path in files:
            if reason := read_checked(path, footer=True)[1]:
                return path, reason
        return None

    def write_part(self, pass_name: str, columns: dict[str, np.ndarray], before=None) -> Path:
        """Write a part; `before(path)`, if given, writes what must be on disk whenever
        the part is (its trajectories), first."""
        if pass_name not in self._counts:
            self._counts[pass_name] = len(self.part_files(pass_name))
        while True:  # numbered after the parts of an earlier (interrupted) run
            path = self.parts_dir / f"{pass_name}-{self._counts[pass_name]:06d}.parquet"
            self._counts[pass_name] += 1
            if not path.exists():
                break
        if before is not None:
            before(path)
        write_table(path, columns)
        return path

    def read_parts(self, pass_name: str, columns: list[str] | None = None) -> Iterator:
        """The saved parts of a pass as pyarrow tables, one file at a time."""
        import pyarrow.parquet as pq

        for path in self.part_files(pass_name):
            yield pq.read_table(path, columns=columns)

    # --- at the end -------------------------------------------------------------------------

    def write_run(self, info: dict[str, Any]) -> None:
        atomic_write_json(self.run_path, info)
