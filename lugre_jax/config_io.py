"""What every TOML config shares: its errors, the checks of its values, `[base]` and
`[simulation]`, and distribution tables' problems (`uq.tables`) said of their file.

Below both the sweep config (`sweep/config.py`) and the design studies (`studies/`), which
read the same tables the same way; above `solver/`, whose `SolverSettings` a
`[simulation]` table becomes. A problem raises `ConfigError` with the file and the key.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from . import checks, defaults
from .errors import InputError
from .model.names import ALL_NAMES, DEFAULTS, FRICTION_MODELS, physical_problems, suggest
from .paths import input_file_problem
from .solver.settings import SOLVER_NAMES, SolverSettings
from .uq.distributions import DistributionError

SIMULATION_KEYS = (
    "t1", "rtol", "atol", "solver", "max_steps", "gates", "n_save", "dt_max", "stop_fraction",
    "friction",
)  # fmt: skip
T = TypeVar("T")


class ConfigError(InputError):
    """A bad config: the message names the file and the key."""

    def __init__(self, path: Path | str, key: str, message: str):
        self.path, self.key = str(path), key
        where = f"{path}: {key}: " if key else f"{path}: "
        super().__init__(where + message)


def check_keys(path, prefix: str, table: dict, allowed: tuple[str, ...]) -> None:
    for key in table:
        if key not in allowed:
            close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.5)
            hint = f" (did you mean '{close[0]}'?)" if close else ""
            raise ConfigError(
                path, f"{prefix}{key}", f"unknown key{hint}; allowed: {', '.join(allowed)}"
            )


def choice(path, key: str, value: Any, choices: tuple[str, ...]) -> str:
    try:
        return checks.choice(value, choices)
    except InputError as exc:
        raise ConfigError(path, key, str(exc)) from None


def number(path, key: str, value: Any, *, integer: bool = False) -> float:
    try:
        return checks.number(value, integer=integer)
    except InputError as exc:
        raise ConfigError(path, key, str(exc)) from None


def strings(path, key: str, value: Any, what: str) -> list[str]:
    """A non-empty list of strings (`what` names them in the error)."""
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise ConfigError(path, key, f"must be a non-empty list of {what}, got {value!r}")
    return value


def parameter_tables(path, key: str, tables: Any, none: str) -> Iterator[tuple[str, str, Any]]:
    """(NAME, its key, its table) for each `[KEY.NAME]`, NAME checked as a parameter's;
    `none`: what to say where `KEY` is not a table of at least one."""
    if not isinstance(tables, dict) or not tables:
        raise ConfigError(path, key, none)
    for name, table in tables.items():
        if name not in ALL_NAMES:
            raise ConfigError(path, f"{key}.{name}", f"unknown parameter{suggest(name)}")
        yield name, f"{key}.{name}", table


def from_table(path, key: str, read: Callable[..., T], *args) -> T:
    """`read(*args)` of the distribution table at `key` (`uq.tables`): its
    `DistributionError` as a `ConfigError` naming the file and the key within the table."""
    try:
        return read(*args)
    except DistributionError as exc:
        raise ConfigError(path, f"{key}.{exc.key}" if exc.key else key, str(exc)) from None


def readable(path, key: str, file: Path) -> None:
    """`ConfigError` at `key` where `file` (the config `path`, or a file it names) cannot
    be read: missing, a directory, no permission."""
    if problem := input_file_problem(file):
        named = "" if Path(file) == Path(path) else f"{file}: "
        raise ConfigError(path, key, named + ("file not found" if problem == "no such file"
                                              else problem))  # fmt: skip


def read_toml(path: Path, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The parsed TOML file, with `overrides` (`apply_overrides`); a file that cannot be
    read or a syntax error is a `ConfigError`."""
    readable(path, "", path)
    try:
        raw = tomllib.loads(path.read_text())
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "", f"not a text file ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"TOML syntax error: {exc}") from None
    return apply_overrides(path, raw, overrides or {})


def apply_overrides(path, raw: dict[str, Any], overrides: dict[str, Any]) -> dict[str, Any]:
    """`raw` with each dotted key of `overrides` (`"design.draws"`, `"params.m.low"`) set
    to its value, as if the file said so: the tables on its way are made where missing,
    and the parser that reads the file checks the result (an unknown key, a bad value)."""
    for dotted, value in overrides.items():
        parts = dotted.split(".")
        if not all(parts):
            raise ConfigError(path, dotted, "an override needs a dotted key, e.g. sweep.n")
        table = raw
        for depth, part in enumerate(parts[:-1]):
            table = table.setdefault(part, {})
            if not isinstance(table, dict):
                where = ".".join(parts[: depth + 1])
                raise ConfigError(path, dotted, f"{where} is not a table")
        table[parts[-1]] = value
    return raw


def parse_override(text: str) -> tuple[str, Any]:
    """`KEY=VALUE` as (the dotted key, the value read as a TOML value: a number, a quoted
    string, a bool, an array, an inline table); a value that is not TOML is the string
    as typed (`solver=Kvaerno3`)."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise InputError(f"malformed override {text!r}: KEY=VALUE, e.g. design.draws=300")
    try:
        return key, tomllib.loads(f"value = {value.strip()}")["value"]
    except tomllib.TOMLDecodeError:
        return key, value.strip()


def tables_sha256(raw: dict[str, Any]) -> str:
    """The sha256 of a config's tables as read (overrides applied), keys in order."""
    text = json.dumps(raw, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def parse_base(path, raw: dict[str, Any]) -> dict[str, float]:
    """The `[base]` overrides of Table 1, checked by name and as a physical member."""
    base = {}
    for name, value in raw.get("base", {}).items():
        if name not in ALL_NAMES:
            raise ConfigError(path, f"base.{name}", f"unknown parameter{suggest(name)}")
        base[name] = number(path, f"base.{name}", value)
    problems = physical_problems({**DEFAULTS, **base})
    if problems:
        raise ConfigError(path, "base", problems[0])
    return base


def parse_shared(path, raw: dict[str, Any]) -> tuple[dict[str, float], SolverSettings]:
    """`[base]` and `[simulation]`, the tables every config has, read the same way."""
    for table in ("base", "simulation"):
        if not isinstance(raw.get(table, {}), dict):
            raise ConfigError(path, table, "must be a table")
    return parse_base(path, raw), parse_simulation(path, raw.get("simulation", {}))


def parse_simulation(path, table: dict) -> SolverSettings:
    """`[simulation]` as `SolverSettings`: what it gives, else `defaults.CONFIG`."""
    check_keys(path, "simulation.", table, SIMULATION_KEYS)
    kw: dict[str, Any] = {}
    for key in ("t1", "rtol", "atol", "dt_max", "stop_fraction"):
        if key in table:
            kw[key] = number(path, f"simulation.{key}", table[key])
    for key in ("max_steps", "n_save"):
        if key in table:
            kw[key] = number(path, f"simulation.{key}", table[key], integer=True)
    if "solver" in table:
        kw["solver"] = choice(path, "simulation.solver", table["solver"], SOLVER_NAMES)
    if "friction" in table:
        kw["friction"] = choice(path, "simulation.friction", table["friction"], FRICTION_MODELS)
    if "gates" in table:
        gates = table["gates"]
        ok = isinstance(gates, list) and all(isinstance(g, list) and len(g) == 2 for g in gates)
        if not ok:
            raise ConfigError(
                path, "simulation.gates", "must be a list of [upper, lower] pairs [m]"
            )
        kw["gates"] = tuple(
            (number(path, "simulation.gates", a), number(path, "simulation.gates", b))
            for a, b in gates
        )
    try:
        return SolverSettings(**{**defaults.CONFIG, **kw})
    except ValueError as exc:  # InputError, or a check below the settings
        raise ConfigError(path, "simulation", str(exc)) from None
