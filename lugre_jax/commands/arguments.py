"""What the commands' parsers share: a parser whose errors are one line, the argument
types, and the arguments several commands take (Dask's TLS flags among them), written
once."""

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


def command(sub, name: str, summary: str, module: str, run) -> argparse.ArgumentParser:
    """The subcommand `name`: `summary` in the list of commands, the docstring of its
    module (`__doc__`) atop its --help, `run(args)` what it does."""
    parser = sub.add_parser(name, help=summary, description=" ".join(module.split()))
    parser.set_defaults(func=run)
    return parser


def _value(text: str, kind: type, what: str, valid, needed: str):
    """`text` as a `kind`, or argparse's error naming `what` was typed and what is needed."""
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not a {what}") from None
    if not valid(value):
        raise argparse.ArgumentTypeError(f"must be {needed}, got {text}")
    return value


def positive_float(text: str) -> float:
    return _value(text, float, "number", lambda v: v > 0 and math.isfinite(v),
                  "a positive number")  # fmt: skip


def count(text: str) -> int:
    return _value(text, int, "whole number", lambda v: v >= 0, "at least 0")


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


def add_tls(parser: argparse.ArgumentParser, whose: str) -> None:
    """Dask's TLS options (`sweep --scheduler`, `worker`), named as `dask scheduler` and
    `dask worker` name them."""
    parser.add_argument("--tls-ca-file", metavar="CA.pem",
                        help="a tls:// cluster's CA certificate (Dask's distributed.comm.tls)")
    parser.add_argument("--tls-cert", metavar="CERT.pem", help=f"{whose} certificate")
    parser.add_argument("--tls-key", metavar="KEY.pem", help=f"{whose} private key")


def tls_client(args):
    """The Dask config of `--tls-*` (`dask_local.tls_config`), for the client made within;
    a no-op without them."""
    import contextlib

    from ..execution.dask_local import tls_config

    settings = tls_config(args.tls_ca_file, args.tls_cert, args.tls_key)
    if not settings:
        return contextlib.nullcontext()
    if not args.scheduler.strip().startswith("tls://"):
        raise UsageError("--tls-ca-file, --tls-cert and --tls-key need a tls://HOST:PORT "
                         "scheduler")  # fmt: skip
    import dask
    import distributed  # noqa: F401 - its config first, else leaving `set` would drop it

    return dask.config.set(settings)
