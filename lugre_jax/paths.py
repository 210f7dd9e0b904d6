"""The paths a user gives (`--out`, `--csv`, `--plot`, a config's files, TLS files),
checked before any work: a file where a directory is needed and the reverse, a parent
that is a file, a place this process may not write or a file it may not read.

Each check has two forms: `*_problem` returns why the path cannot be used, in a few
words (None: it can), for a caller that words its own error (a `ConfigError` naming the
config's key); `check_*` raises `PathError` naming the path. Permissions are asked of
the OS (`os.access`), which answers for this process as it runs.
"""

from __future__ import annotations

import os
from pathlib import Path

from .errors import UsageError


class PathError(UsageError):
    """A path given to lugre_jax cannot be used as asked (one line, exit 2 in the CLI)."""


def _nearest(path: Path) -> Path:
    """The nearest of `path` and its parents that exists (a relative path ends at '.')."""
    return next((p for p in (path, *path.parents) if os.path.lexists(p)), Path("."))


def _parent_problem(path: Path) -> str | None:
    """Why nothing can be made in or at `path`, from its nearest existing part."""
    parent = _nearest(path)
    if not parent.is_dir():
        return f"its parent {parent} is a file, not a directory"
    if not os.access(parent, os.W_OK | os.X_OK):
        return f"cannot write in {parent} (permission denied)"
    return None


def output_file_problem(path: str | Path) -> str | None:
    """Why a file cannot be written at `path` (made with its parents where missing)."""
    path = Path(path)
    if path.is_dir():
        return "is a directory, not a file"
    if os.path.lexists(path) and not os.access(path, os.W_OK):
        return "cannot be written (permission denied)"
    return _parent_problem(path.parent)  # files are written beside, then renamed


def output_dir_problem(path: str | Path) -> str | None:
    """Why a directory cannot be written at `path` (made with its parents where missing)."""
    path = Path(path)
    if os.path.lexists(path) and not path.is_dir():
        return "exists and is not a directory"
    if path.is_dir() and not os.access(path, os.W_OK | os.X_OK):
        return "cannot write in it (permission denied)"
    return None if path.is_dir() else _parent_problem(path)


def input_file_problem(path: str | Path) -> str | None:
    """Why the file `path` cannot be read."""
    path = Path(path)
    if path.is_dir():
        return "is a directory, not a file"
    if not path.exists():
        parent = _nearest(path.parent)
        if parent != path.parent and not parent.is_dir():
            return f"no such file (its parent {parent} is a file)"
        return "no such file"
    if not os.access(path, os.R_OK):
        return "cannot be read (permission denied)"
    return None


def check_output_file(path: str | Path, what: str = "file") -> Path:
    """`path`, where a file can be written; else `PathError`. `what` names it."""
    if problem := output_file_problem(path):
        raise PathError(f"{path}: {problem}; cannot write the {what} there")
    return Path(path)


def check_output_dir(path: str | Path, what: str = "output directory") -> Path:
    """`path`, where a directory can be written; else `PathError`."""
    if problem := output_dir_problem(path):
        raise PathError(f"{path}: {problem}; cannot use it as the {what}")
    return Path(path)


def check_input_file(path: str | Path, what: str = "file") -> Path:
    """`path`, a file that can be read; else `PathError`."""
    if problem := input_file_problem(path):
        raise PathError(f"{path}: {problem}; cannot read the {what}")
    return Path(path)
