"""What the Python API's functions take: a config given as a path, a dict of its tables or
a loaded config, with overrides by keyword; and where the results go (`out`, or a
temporary directory removed at exit)."""

from __future__ import annotations

import atexit
import copy
import os
import shutil
import tempfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

from ..config_io import apply_overrides, read_toml
from ..errors import InputError

T = TypeVar("T")
# Where a dict config is said to come from, in errors and run.json's `config_path`.
DICT_PATH = "<dict>"


def dotted(overrides: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """`overrides` as dotted keys (`config_io.apply_overrides`): `sweep={"n": 512}` is
    `"sweep.n": 512`, nested dicts merge key by key (an empty one changes nothing), dotted
    keys stay as they are."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if isinstance(value, Mapping):
            out.update(dotted(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def parsed(config: Any, overrides: Mapping[str, Any], loaded: type, what: str,
           parse: Callable[[dict[str, Any], Path], T]
           ) -> tuple[T, dict[str, Any] | None]:  # fmt: skip
    """The `loaded` config (a `SweepConfig`, a `DesignConfig`) that `config` gives, and its
    tables as read, overrides applied (None where `config` was loaded already): a path's
    are read from the file, a dict's copied, and `parse(raw, path)` checks them.

    **Raises:** `InputError` where `config` is none of a path, a dict and a `loaded`, or
    is a loaded config given overrides (it was checked as it is); `ConfigError` where the
    file cannot be read or the config is bad (`parse`'s)."""
    flat = dotted(overrides)
    if isinstance(config, loaded):
        if flat:
            raise InputError(f"overrides ({', '.join(flat)}) need the config as a path or "
                             f"a dict: a loaded {loaded.__name__} is used as it is")  # fmt: skip
        return config, None
    if isinstance(config, Mapping):
        path = Path(DICT_PATH)
        raw = apply_overrides(path, copy.deepcopy(dict(config)), flat)
    elif isinstance(config, str | os.PathLike):
        path = Path(config)
        raw = read_toml(path, flat)
    else:
        raise InputError(f"config must be a path, a dict of the {what} config's tables or "
                         f"a loaded {loaded.__name__}, got {type(config).__name__}")  # fmt: skip
    return parse(copy.deepcopy(raw), path), raw


# Temporary output directories, removed at exit (`output_dir`).
_temporary: list[Path] = []


def output_dir(out: str | os.PathLike | None, kind: str) -> tuple[Path, bool]:
    """(where the results go, whether it is temporary): `out`, or with `out=None` a new
    directory in the system's temporary one (`$TMPDIR`, else /tmp), removed at exit."""
    if out is not None:
        return Path(out), False
    directory = Path(tempfile.mkdtemp(prefix=f"lugre-jax-{kind}-"))
    _temporary.append(directory)
    return directory, True


def remove(directory: Path) -> None:
    """Remove the temporary `directory` now (a study refused before writing anything)."""
    shutil.rmtree(directory, ignore_errors=True)


def _remove_temporary() -> None:
    for directory in _temporary:
        remove(directory)


atexit.register(_remove_temporary)
