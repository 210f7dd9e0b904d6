"""The model parameters as a pytree: `Params`, Table 1 of the paper by default.

Names, defaults, units and the checks of physical values are plain data in `names.py`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import equinox as eqx
import jax

from .names import (
    ALL_NAMES,
    DEFAULTS,
    DESCRIPTIONS,
    PARAM_NAMES,
    REGULARIZATION_NAMES,
    UNITS,
    ParameterError,
    check_name,
    parse_assignment,
    physical_problems,
    suggest,
)

__all__ = ["ALL_NAMES", "DEFAULTS", "DESCRIPTIONS", "PARAM_NAMES", "REGULARIZATION_NAMES",
           "UNITS", "ParameterError", "Params", "check_name", "parse_assignment",
           "columns_example", "physical_problems", "suggest"]  # fmt: skip


def _is_concrete(x: Any) -> bool:
    return not isinstance(x, jax.core.Tracer)


class Params(eqx.Module):
    """Parameters of the cylinder model; defaults are Table 1 of the paper (SI units).

    Every field may be a scalar or an array (a batch of members). Values are checked at
    construction when they are concrete (not inside `jit`/`vmap`).
    """

    m: Any = DEFAULTS["m"]
    m0: Any = DEFAULTS["m0"]
    C: Any = DEFAULTS["C"]
    E: Any = DEFAULTS["E"]
    sigma0: Any = DEFAULTS["sigma0"]
    sigma1: Any = DEFAULTS["sigma1"]
    sigma2: Any = DEFAULTS["sigma2"]
    Fs: Any = DEFAULTS["Fs"]
    Fc: Any = DEFAULTS["Fc"]
    vs: Any = DEFAULTS["vs"]
    n: Any = DEFAULTS["n"]
    A2: Any = DEFAULTS["A2"]
    V0: Any = DEFAULTS["V0"]
    g: Any = DEFAULTS["g"]
    t_open: Any = DEFAULTS["t_open"]
    v_reg: Any = DEFAULTS["v_reg"]
    p_reg: Any = DEFAULTS["p_reg"]

    def __check_init__(self):
        leaves = [getattr(self, name) for name in ALL_NAMES]
        if all(_is_concrete(x) for x in leaves):
            problems = physical_problems(self.as_dict())
            if problems:
                raise ParameterError(problems[0])

    def replace(self, **changes: Any) -> Params:
        """A copy with some parameters changed; unknown names raise `ParameterError`."""
        for name in changes:
            check_name(name)
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, Any]:
        return {name: getattr(self, name) for name in ALL_NAMES}

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], base: Params | None = None) -> Params:
        """Table 1 (or `base`) with `values` applied, checking names and values."""
        base = cls() if base is None else base
        return base.replace(**dict(values))


def columns_example(shape) -> dict[str, jax.ShapeDtypeStruct]:
    """The signature of a {parameter name: float64 array of `shape`} argument, the
    columns that `Params(**columns)` takes: an exported solve's example (`compiled.py`)."""
    import numpy as np

    return {name: jax.ShapeDtypeStruct(shape, np.float64) for name in ALL_NAMES}
