"""The project's own exceptions: a user's mistake, which the CLI reports as one line with
exit code 2. Any other exception that reaches the CLI is a bug in lugre_jax, shown with
its traceback (exit code 1).

Each layer raises its own kind (`ConfigError`, `ParameterError`, `StoreError`,
`SchedulerError`, ...), and every kind derives from `UsageError`, so the CLI names only
that one class. This module imports nothing, so every layer can import it.
"""

from __future__ import annotations


class UsageError(Exception):
    """A user's mistake (a bad value, a missing or damaged file, an unreachable scheduler):
    the message says what and where, in one line."""


class InputError(UsageError, ValueError):
    """A value given to lugre_jax is not valid: a `ValueError` too, as the API's callers
    may expect."""
