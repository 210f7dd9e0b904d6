"""The CLI's contract for errors: a user's mistake (a project exception, `UsageError` and
its kin) is one line with exit code 2; anything else is a bug, shown with its traceback,
exit code 1, and a line asking for a report."""

import pytest

from lugre_jax import cli
from lugre_jax.errors import InputError, UsageError
from lugre_jax.execution.dask_local import SchedulerError
from lugre_jax.model.names import ParameterError
from lugre_jax.paths import PathError
from lugre_jax.sweep.config import ConfigError
from lugre_jax.sweep.results import NotASweep
from lugre_jax.sweep.size import SizeError
from lugre_jax.sweep.store import DamagedFile, StoreError
from lugre_jax.uq.copula import CorrelationError
from lugre_jax.uq.distributions import DistributionError

PROJECT_ERRORS = [ParameterError, ConfigError, DistributionError, CorrelationError,
                  StoreError, SizeError, SchedulerError, PathError, DamagedFile,
                  NotASweep]  # fmt: skip


@pytest.mark.parametrize("error", PROJECT_ERRORS)
def test_every_project_exception_is_a_usage_error(error):
    assert issubclass(error, UsageError)


@pytest.mark.parametrize("error", [ParameterError, ConfigError, DistributionError,
                                   CorrelationError, InputError])  # fmt: skip
def test_bad_values_are_still_value_errors_for_the_api(error):
    assert issubclass(error, ValueError)


def test_a_bad_solver_setting_is_one_line_exit_2(capsys):
    """SolverSettings' own check (rtol outside (0, 1)), not argparse's."""
    assert cli.main(["simulate", "--rtol", "2"]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "rtol and atol must lie in (0, 1)" in lines[0]


@pytest.mark.parametrize("error", [ValueError("a bug's message"), KeyError("a bug's key")])
def test_an_internal_error_is_a_bug_with_traceback_exit_1(monkeypatch, capsys, error):
    """A plain ValueError (or any other non-project exception) from inside the code is not
    the user's mistake: it must not be reported as if the input were wrong."""
    import lugre_jax.model.steady

    def broken(*args, **kwargs):
        raise error

    monkeypatch.setattr(lugre_jax.model.steady, "steady_summary", broken)
    assert cli.main(["steady"]) == 1
    err = capsys.readouterr().err
    assert "Traceback (most recent call last)" in err
    assert f"{type(error).__name__}: " in err and "in broken" in err  # where it was raised
    last = err.strip().splitlines()[-1]
    assert "internal error" in last and "please report it" in last
    assert "lugre-jax: error:" not in err  # not the usage-error line
