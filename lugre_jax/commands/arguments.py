"""What the commands' parsers share: a parser whose errors are one line, the argument
types, and the arguments several commands take, written once."""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence
from typing import Any

from ..errors import UsageError

# The CLI's words for the arguments a project error names (`errors.AdvisingError`).
FLAGS = {"resume": "--resume", "replace": "--replace", "extend": "--extend", "out": "--out"}


class Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too; keep it short)
        raise UsageError(message)


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a number") from None
    if not value > 0 or not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return value


def count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be at least 0, got {text}")
    return value


def add_params(parser: argparse.ArgumentParser) -> None:
    """`--set NAME=VALUE`: a member's parameters (simulate, steady, compare)."""
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a parameter other than Table 1's (repeatable), e.g. --set m=90")


def params_from(assignments: Sequence[str]):
    """The member of `--set NAME=VALUE`s (Table 1 elsewhere)."""
    from ..model.params import Params, parse_assignment

    return Params.from_mapping(dict(parse_assignment(text) for text in assignments))


def add_overrides(parser: argparse.ArgumentParser, example: str) -> None:
    """`--set KEY=VALUE`: any key of a TOML config (sweep, design)."""
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        dest="overrides",
                        help="replace or add a config key by its dotted path, the value read "
                        f"as TOML (a number, string, bool, array; repeatable), e.g. --set "
                        f"{example}; checked as the file's keys are")  # fmt: skip


def overrides_from(assignments: Sequence[str]) -> dict[str, Any]:
    """{dotted key: value} of `--set KEY=VALUE`s, the last of a key winning."""
    from ..config_io import parse_override

    return dict(parse_override(text) for text in assignments)


def add_out(parser: argparse.ArgumentParser, default: str | None = None,
            help: str | None = None) -> None:  # fmt: skip
    """`--out DIR`: required, or with a default under results/."""
    if default is None:
        parser.add_argument("--out", required=True, metavar="DIR",
                            help=help or "output directory")
    else:
        parser.add_argument("--out", default=default, metavar="DIR",
                            help=f"output directory (default {default})")


def add_friction(parser: argparse.ArgumentParser, note: str = "") -> None:
    from ..defaults import API
    from ..model.names import FRICTION_MODELS

    parser.add_argument("--friction", default=API["friction"], choices=FRICTION_MODELS,
                        help=f"friction model (default {API['friction']}{note})")


def print_json(value: Any) -> None:
    """One JSON object on stdout, NaN as null."""
    import json

    from ..sweep.uncertainty import json_safe

    print(json.dumps(json_safe(value)))
