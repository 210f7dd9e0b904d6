"""The model's parameters as plain data: names, Table 1 of the paper, units, checks.

Free of JAX, so that processes that only read configs and coordinate (the CLI, a sweep's
coordinator) start fast, and of NumPy until a value is checked (the CLI's parser reads the
names); `params.Params` is the pytree the solver uses.
"""

from __future__ import annotations

import difflib
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

from ..errors import InputError

# Public names, in the order of the issue tracker's contract. They are the API, the CLI
# `--set` names, the config keys and the result columns.
PARAM_NAMES: tuple[str, ...] = (
    "m", "m0", "C", "E", "sigma0", "sigma1", "sigma2",
    "Fs", "Fc", "vs", "n", "A2", "V0", "g", "t_open",
)  # fmt: skip
# Regularization constants (documented in `cylinder.py`): parameters too, so a user can
# sweep them and tests can show the results do not depend on them.
REGULARIZATION_NAMES: tuple[str, ...] = ("v_reg", "p_reg")
ALL_NAMES: tuple[str, ...] = PARAM_NAMES + REGULARIZATION_NAMES

UNITS: dict[str, str] = {
    "m": "kg", "m0": "kg", "C": "m^3/(s*Pa^0.5)", "E": "Pa", "sigma0": "N/m",
    "sigma1": "N*s/m", "sigma2": "N*s/m", "Fs": "N", "Fc": "N", "vs": "m/s", "n": "-",
    "A2": "m^2", "V0": "m^3", "g": "m/s^2", "t_open": "s", "v_reg": "m/s", "p_reg": "Pa",
}  # fmt: skip

# The units of every other column a run produces, SI as the tables and JSON hold them
# (docs/model.md): the metrics (a gate's by its prefix), the trajectory's signals, and
# the table's bookkeeping columns ("-": a number without a unit; "": not a number).
METRIC_UNITS: dict[str, str] = {
    "v_plateau": "m/s", "settled": "-", "v_peak": "m/s", "t_peak": "s", "p2_peak": "Pa",
    "p2_plateau": "Pa", "F_plateau": "N", "x_end": "m", "t_end": "s", "t_settle": "s",
    "t_gate": "s", "v_gate": "m/s", "overshoot": "-", "stability_margin": "1/s",
    "judder_frequency": "Hz",
}  # fmt: skip
TRAJECTORY_UNITS: dict[str, str] = {
    "t": "s", "x": "m", "v": "m/s", "a": "m/s^2", "z": "m", "p2": "Pa", "F": "N", "Q": "m^3/s",
}  # fmt: skip
BOOKKEEPING_UNITS: dict[str, str] = {"member": "-", "num_steps": "-", "status": "", "pass": ""}
# What people read (the report, figures, the CLI's text) shows pressures in bar; the
# parquet table, run.json and the CLI's JSON keep Pa.
FOR_PEOPLE: dict[str, tuple[str, float]] = {"Pa": ("bar", 1e-5)}


def _gate_base(name: str) -> str:
    """'t_gate3' → 't_gate': the gate metrics share their unit."""
    for prefix in ("t_gate", "v_gate"):
        if name.startswith(prefix) and name[len(prefix) :].isdigit():
            return prefix
    return name


def is_metric(column: str) -> bool:
    """Whether `column` is a metric of a run (a gate's included, `overshoot` too)."""
    return _gate_base(column) in METRIC_UNITS


def _split_elasticity(rest: str) -> tuple[str, str] | None:
    """'v_plateau_sigma0' → ('v_plateau', 'sigma0'): the longest parameter name at the end
    (parameter names hold underscores too: 'v_reg')."""
    for name in sorted(ALL_NAMES, key=len, reverse=True):
        if rest.endswith("_" + name) and len(rest) > len(name) + 1:
            return rest[: -len(name) - 1], name
    return None


def _quotient(numerator: str, denominator: str) -> str:
    wrap = lambda u: f"({u})" if any(c in u for c in "/*") else u  # noqa: E731
    return f"{wrap(numerator)}/{wrap(denominator)}"


def unit(column: str) -> str:
    """The SI unit of any column: a parameter, a metric, a trajectory signal, a
    derivative `d_<metric>_d_<param>` (the quotient of theirs) or an elasticity
    `e_<metric>_<param>` ("-"). Raises KeyError for a name that is none of them."""
    base = _gate_base(column)
    for table in (UNITS, METRIC_UNITS, TRAJECTORY_UNITS, BOOKKEEPING_UNITS):
        if base in table:
            return table[base]
    if column.startswith("d_") and "_d_" in column[2:]:
        metric, _, param = column[2:].rpartition("_d_")
        return _quotient(unit(metric), unit(param))
    if column.startswith("e_") and (parts := _split_elasticity(column[2:])):
        unit(parts[0])  # a known metric, else KeyError
        return "-"
    raise KeyError(f"no unit known for column '{column}'")


def unit_for_people(column: str) -> tuple[str, float]:
    """(unit, factor): the unit `column` is shown in to people and the factor from its SI
    value (pressures in bar, `FOR_PEOPLE`), derivatives converted on both sides."""
    if column.startswith("d_") and "_d_" in column[2:]:
        metric, _, param = column[2:].rpartition("_d_")
        (top, f_top), (bottom, f_bottom) = unit_for_people(metric), unit_for_people(param)
        return _quotient(top, bottom), f_top / f_bottom
    si = unit(column)
    return FOR_PEOPLE.get(si, (si, 1.0))


def label(column: str) -> str:
    """'v_plateau [m/s]', 'p2_peak [bar]': a column's name with its unit for people."""
    shown, _ = unit_for_people(column)
    return f"{column} [{shown}]" if shown else column


DESCRIPTIONS: dict[str, str] = {
    "m": "load mass (steel plates)",
    "m0": "tare mass of piston and rod",
    "C": "equivalent throttle coefficient, Q = C*sqrt(p2)",
    "E": "effective bulk modulus of the oil",
    "sigma0": "bristle stiffness",
    "sigma1": "bristle (micro-viscous) damping",
    "sigma2": "viscous friction coefficient",
    "Fs": "static (break-away) friction force",
    "Fc": "Coulomb friction force",
    "vs": "Stribeck velocity",
    "n": "Stribeck exponent (0.05 as printed in Table 1)",
    "A2": "rod-chamber annulus area",
    "V0": "initial rod-chamber oil volume",
    "g": "gravitational acceleration",
    "t_open": "valve opening time: C ramps from 0 over it (C1 smoothstep; 0: at once)",
    "v_reg": "velocity regularization: |v| ~ sqrt(v^2 + v_reg^2)",
    "p_reg": "pressure regularization: sqrt(p) ~ p/(p^2 + p_reg^2)^(1/4)",
}

# What every other column is, for labelled outputs (the trajectory Dataset's `long_name`).
OUTPUT_DESCRIPTIONS: dict[str, str] = {
    "t": "time", "x": "piston travel", "v": "piston velocity", "a": "piston acceleration",
    "z": "bristle deflection", "p2": "rod-chamber pressure", "F": "friction force",
    "Q": "flow through the throttle", "member": "member id", "status": "run's status",
    "num_steps": "solver steps", "pass": "solver pass", "v_plateau": "plateau velocity",
    "settled": "settled by t1", "v_peak": "peak velocity", "t_peak": "time of peak velocity",
    "p2_peak": "peak rod-chamber pressure", "p2_plateau": "plateau rod-chamber pressure",
    "F_plateau": "plateau friction force", "x_end": "travel at the end of the run",
    "t_end": "time the run ended", "t_settle": "settling time (2 % band)",
    "t_gate": "travel time between gates", "v_gate": "mean velocity between gates",
    "overshoot": "velocity overshoot, v_peak/v_plateau - 1",
    "stability_margin": "plateau's stability margin at x = 0, -max Re(eigenvalue)",
    "judder_frequency": "plateau's least-damped oscillation frequency at x = 0",
}  # fmt: skip


def long_name(column: str) -> str:
    """What `column` is, in words: 'piston velocity', 'd(piston velocity)/d(load mass
    (steel plates))' for a derivative, 'elasticity of ...' for an elasticity; the name
    itself where none is known."""
    base = _gate_base(column)
    known = {**DESCRIPTIONS, **OUTPUT_DESCRIPTIONS}
    if base in known:
        gate = column[len(base) :]
        return known[base] + (f" {gate}" if gate else "")
    if column.startswith("d_") and "_d_" in column[2:]:
        metric, _, param = column[2:].rpartition("_d_")
        return f"d({long_name(metric)})/d({long_name(param)})"
    if column.startswith("e_") and (parts := _split_elasticity(column[2:])):
        return f"elasticity of {long_name(parts[0])} to {long_name(parts[1])}"
    return column


# Table 1 of the paper (SI units), and the regularization constants (ours).
DEFAULTS: dict[str, float] = {
    "m": 82.0, "m0": 3.0, "C": 0.337e-6, "E": 1e8, "sigma0": 5e6, "sigma1": 0.1,
    "sigma2": 30.0, "Fs": 180.0, "Fc": 56.0, "vs": 0.0125, "n": 0.05, "A2": 31.416e-4,
    "V0": 628.32e-6, "g": 9.81, "t_open": 0.0, "v_reg": 1e-6, "p_reg": 10.0,
}  # fmt: skip


# The friction models of `friction.MODELS`, by name.
FRICTION_MODELS: tuple[str, ...] = ("coulomb", "stribeck", "dahl", "lugre")


def check_choice(value: str, choices: tuple[str, ...], what: str) -> str:
    """`value` if it is one of `choices`, else `InputError` suggesting the closest one."""
    if value in choices:
        return value
    close = difflib.get_close_matches(str(value).lower(), list(choices), n=1, cutoff=0.4)
    hint = f" (did you mean '{close[0]}'?)" if close else ""
    raise InputError(f"unknown {what} '{value}'{hint}; known: {', '.join(choices)}")


class ParameterError(InputError):
    """Bad parameter input: an unknown name or a non-physical value."""


def suggest(name: str, choices: tuple[str, ...] = ALL_NAMES) -> str:
    """' (did you mean 'x'?)' for the closest known name, or ''. A word of a parameter's
    description counts as much as its name ('mass' → 'm', 'stiffness' → 'sigma0')."""
    lowered = {c.lower(): c for c in choices}
    if name.lower() in lowered:  # a wrong case is the likeliest slip: 'fs' → 'Fs'
        return f" (did you mean '{lowered[name.lower()]}'?)"
    close = _closest(name, choices)
    return f" (did you mean '{close}'?)" if close else ""


def _closest(name: str, choices: tuple[str, ...], cutoff: float = 0.6) -> str | None:
    """The choice whose name, or a word of whose description, is most similar to `name`;
    None where nothing reaches `cutoff` (difflib's ratio; a name also at 0.4, as
    before, since short names like 'E' rarely score higher)."""
    typed = name.lower()
    best, best_score = None, 0.0
    for choice in choices:
        score = difflib.SequenceMatcher(None, typed, choice.lower()).ratio()
        score = score if score >= 0.4 else 0.0
        words = DESCRIPTIONS.get(choice, "").lower().replace("(", " ").replace(")", " ")
        for word in words.replace(",", " ").split():
            if len(word) > 2:
                ratio = difflib.SequenceMatcher(None, typed, word).ratio()
                score = max(score, ratio if ratio >= cutoff else 0.0)
        if score > best_score:
            best, best_score = choice, score
    return best


def check_name(name: str) -> None:
    if name not in ALL_NAMES:
        raise ParameterError(
            f"unknown parameter '{name}'{suggest(name)}; known: {', '.join(ALL_NAMES)}"
        )


# The sign each parameter must have: > 0 ("positive") or >= 0 ("non-negative"). Read by
# the checks below and by distributions, which must not put probability beyond it.
SIGNS: dict[str, str] = {
    "m": "positive", "m0": "non-negative", "C": "positive", "E": "positive",
    "sigma0": "positive", "sigma1": "non-negative", "sigma2": "non-negative",
    "Fc": "positive", "vs": "positive", "n": "positive", "A2": "positive", "V0": "positive",
    "g": "positive", "t_open": "non-negative", "v_reg": "positive", "p_reg": "positive",
}  # fmt: skip


def _sign_rule(name: str):
    if SIGNS[name] == "positive":
        return (name, lambda p: getattr(p, name) > 0, "must be positive")
    return (name, lambda p: getattr(p, name) >= 0, "must be non-negative")


# (predicate on values, message). Written with numpy so a whole batch is checked at once;
# the message names the first offending value.
_RULES: tuple[tuple[str, Any, str], ...] = (
    *(_sign_rule(name) for name in ("m", "m0", "C", "E", "sigma0", "sigma1", "sigma2", "Fc")),
    ("Fc", lambda p: p.Fc <= p.Fs, "must not exceed Fs"),
    *(_sign_rule(name) for name in ("vs", "n", "A2", "V0", "g", "t_open", "v_reg", "p_reg")),
)


def physical_problems(values: Mapping[str, Any]) -> list[str]:
    """Sentences describing every non-physical value (empty when all are fine).

    `values` maps every name in `ALL_NAMES` to a scalar or an array (a batch of members).
    """
    import numpy as np

    arrays = {name: np.asarray(values[name], dtype=float) for name in ALL_NAMES}
    view = _Namespace(arrays)
    problems = []
    for name, value in arrays.items():
        bad = ~np.isfinite(value)
        if bad.any():
            problems.append(f"{name} must be finite, got {_first(value, bad)}")
    if problems:
        return problems
    for name, rule, text in _RULES:
        ok = np.broadcast_to(rule(view), np.broadcast_shapes(*(a.shape for a in arrays.values())))
        if not ok.all():
            value = np.broadcast_to(arrays[name], ok.shape)
            problems.append(f"{name} {text}, got {_first(value, ~ok)}")
    return problems


class _Namespace:
    def __init__(self, values):
        self.__dict__.update(values)


def _first(values: np.ndarray, mask: np.ndarray) -> str:
    import numpy as np

    bad = values[mask] if values.ndim else values
    first = float(np.ravel(bad)[0])
    where = (
        f" at member {int(np.flatnonzero(np.ravel(mask))[0])}"
        if values.ndim and values.size > 1
        else ""
    )
    return f"{first:g}{where}"


def parse_assignment(text: str) -> tuple[str, float]:
    """'NAME=VALUE' → (name, value), with clear errors for malformed input."""
    if "=" not in text:
        raise ParameterError(f"malformed assignment '{text}': expected NAME=VALUE, e.g. m=90")
    name, _, raw = text.partition("=")
    name, raw = name.strip(), raw.strip()
    check_name(name)
    try:
        value = float(raw)
    except ValueError:
        raise ParameterError(f"malformed value in '{text}': '{raw}' is not a number") from None
    return name, value
