"""Distribution tables: a config's `{ dist = NAME, KEY = VALUE, ... }` read into a checked
marginal. The one reader of distribution names and their keys: a sweep's `[params.NAME]`
(robust design's uncertain inputs are a sweep's `[params]`) and a Bayes prior
`[design.infer.NAME]` say the same of the same table.

A problem raises `DistributionError(key, message)`, `key` within the table ("" for the
table itself); `config_io.distribution` names the file and the table.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from .. import checks
from ..errors import InputError
from ..model.names import SIGNS
from . import distributions as dists
from .distributions import DistributionError

SCALES = ("linear", "log")


@dataclasses.dataclass(frozen=True)
class DistributionTable:
    """A table read: `dist`, its keys' values (`dists.KEYS[dist]`), the uniform's scale,
    and the marginal they make."""

    dist: str
    values: dict[str, float]
    scale: str
    marginal: dists.Marginal


def names_a_distribution(table: Mapping[str, Any]) -> bool:
    """Whether a sweep's `[params.NAME]` names a distribution: `dist = "uniform"` is the
    range it is without one (the same members)."""
    return table.get("dist", "uniform") != "uniform"


def scale(table: Mapping[str, Any]) -> str:
    """The table's `scale` (linear where absent), checked."""
    value = table.get("scale", "linear")
    if value not in SCALES:
        raise DistributionError("scale", f"must be one of {', '.join(SCALES)}, got {value!r}")
    return value


def read(table: Any, name: str) -> DistributionTable:
    """The table of parameter `name`: its `dist` and that distribution's keys, each a
    number, the values valid for it, and refused where it puts more than
    `NONPHYSICAL_TOLERANCE` of its probability where `name` is not physical."""
    if not isinstance(table, Mapping) or "dist" not in table:
        raise DistributionError("", f"must be a table with dist (one of "
                                f"{', '.join(dists.NAMES)}) and its keys")  # fmt: skip
    dist = _checked("dist", checks.choice, table["dist"], dists.NAMES)
    needed = dists.KEYS[dist]
    allowed = needed + dists.OPTIONAL_KEYS.get(dist, ())
    for key in table:
        if key != "dist" and key not in allowed:
            raise DistributionError(key, f"is not a key of dist = '{dist}' (its keys: "
                                    f"{', '.join(allowed)})")  # fmt: skip
    for key in needed:
        if key not in table:
            raise DistributionError(key, f"is missing (dist = '{dist}' takes "
                                    f"{', '.join(needed)})")  # fmt: skip
    values = {key: _checked(key, checks.number, table[key]) for key in needed}
    read_scale = scale(table)
    marginal = dists.make(dist, values, read_scale)
    sign = SIGNS.get(name)
    mass = 0.0 if sign is None else dists.mass_below(marginal, 0.0)
    if mass > dists.NONPHYSICAL_TOLERANCE:
        hint = "" if dist == "lognormal" else (
            "; use dist = 'truncnormal' with low = 0 or above, or dist = 'lognormal'")
        raise DistributionError("", f"puts a probability of {mass:.3g} on {name} "
                                f"{'≤' if sign == 'positive' else '<'} 0, but {name} must be "
                                f"{sign}{hint}")  # fmt: skip
    return DistributionTable(dist, values, read_scale, marginal)


def _checked(key: str, check, *args):
    """`check(*args)`, its `InputError` said of `key`."""
    try:
        return check(*args)
    except InputError as exc:
        raise DistributionError(key, str(exc)) from None
