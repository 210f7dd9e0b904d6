"""Checks of a user's values that do not know where the values came from: one of a few
names, a finite number. Each raises `InputError` with a sentence about the value alone;
the config layer (`config_io`) prefixes the file and the key, and `uq.tables` the key of
a distribution table, so that every reader of a config speaks the same words.

Below every layer that reads input: it imports only `errors`.
"""

from __future__ import annotations

import difflib
import math
from typing import Any

from .errors import InputError


def choice(value: Any, choices: tuple[str, ...]) -> str:
    """`value` if it is one of `choices`, else `InputError` suggesting the closest one."""
    if value not in choices:
        close = difflib.get_close_matches(str(value), choices, n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise InputError(f"unknown value {value!r}{hint}; one of {', '.join(choices)}")
    return value


def number(value: Any, *, integer: bool = False) -> float:
    """`value` as a float (an int with `integer`), else `InputError`: a bool, a string or
    a non-finite number is refused."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"must be a number, got {value!r}")
    if integer and not (isinstance(value, int) or float(value).is_integer()):
        raise InputError(f"must be a whole number, got {value!r}")
    if not math.isfinite(value):
        raise InputError(f"must be finite, got {value!r}")
    return int(value) if integer else float(value)
