"""The project's own exceptions: a user's mistake, which the CLI reports as one line with
exit code 2. Any other exception that reaches the CLI is a bug in lugre_jax, shown with
its traceback (exit code 1).

Each layer raises its own kind (`ConfigError`, `ParameterError`, `StoreError`,
`SchedulerError`, ...), and every kind derives from `UsageError`, so the CLI names only
that one class. This module imports nothing, so every layer can import it.

A message names the arguments that would help as fields (`{resume}`), not as one
caller's words: it reads as a Python caller passes them (`resume=True`), and the CLI says
its flags instead (`--resume`, `AdvisingError.render`).
"""

from __future__ import annotations

from collections.abc import Mapping

# A field of a message, as a Python caller of `run_sweep` passes it.
ARGUMENTS = {"resume": "resume=True", "replace": "replace=True", "extend": "extend",
             "out": "out_dir"}  # fmt: skip


def fill(template: str, words: Mapping[str, str]) -> str:
    """`template` with each `{name}` of `words` replaced (any other brace left as it is:
    a message quotes paths and values)."""
    for name, word in words.items():
        template = template.replace("{" + name + "}", word)
    return template


class AdvisingError(Exception):
    """An exception whose message may name the arguments that would help, as fields
    (`{resume}`, `{replace}`, `{extend}`, `{out}`: `ARGUMENTS`)."""

    def __init__(self, message: object = "", *args: object):
        self.template = str(message)
        super().__init__(fill(self.template, ARGUMENTS), *args)

    def render(self, words: Mapping[str, str]) -> str:
        """The message in another caller's words for its fields (the CLI's flags)."""
        return fill(self.template, {**ARGUMENTS, **words})


class UsageError(AdvisingError):
    """A user's mistake (a bad value, a missing or damaged file, an unreachable scheduler):
    the message says what and where, in one line."""


class InputError(UsageError, ValueError):
    """A value given to lugre_jax is not valid: a `ValueError` too, as the API's callers
    may expect."""
