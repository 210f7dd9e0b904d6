"""What a newcomer meets at the command line (issue 31): suggestions by name and
description, every subcommand described with its defaults, simulate's units and its note
on a missing gate time, the progress line while a solve compiles, both rates named."""

import argparse
import fcntl
import json
import time

import pytest

from lugre_jax import cli
from lugre_jax.cache import source_tag
from lugre_jax.execution import progress
from lugre_jax.model.names import unit


@pytest.mark.parametrize(("typed", "meant"), [("mass", "m"), ("stiffness", "sigma0"),
                                              ("modulus", "E"), ("sigma_0", "sigma0"),
                                              ("fs", "Fs")])  # fmt: skip
def test_unknown_names_suggest_by_name_and_description(typed, meant, capsys):
    assert cli.main(["simulate", "--set", f"{typed}=90"]) == 2
    err = capsys.readouterr().err
    assert f"unknown parameter '{typed}' (did you mean '{meant}'?)" in err


def _subparsers(parser):
    (action,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return action.choices


def test_every_subcommand_has_a_description_and_states_its_defaults():
    for name, sub in _subparsers(cli.build_parser()).items():
        assert sub.description and len(sub.description) > 40, name
        for action in sub._actions:
            default = action.default
            if default in (None, False, [], argparse.SUPPRESS) or action.required:
                continue
            if action.dest == "help":
                continue
            text = action.help or ""
            assert "default" in text, (name, action.dest, text)


def test_default_simulate_says_why_its_gate_time_is_missing(capsys):
    assert cli.main(["simulate", "--json"]) == 0
    metrics = json.loads(capsys.readouterr().out)
    assert metrics["status"] == "ok" and metrics["t_gate0"] is None
    assert "did not pass both of its gates" in metrics["note"] and "--t1" in metrics["note"]
    assert metrics["units"] == {k: unit(k) for k in metrics if k not in ("units", "note")}
    assert metrics["units"]["p2_peak"] == "Pa"
    assert cli.main(["simulate"]) == 0
    text = capsys.readouterr().out
    assert "bar" in next(line for line in text.splitlines() if line.startswith("p2_peak"))
    assert "v_plateau" in text and "m/s" in text and text.rstrip().splitlines()[-1].startswith(
        "note: t_gate0 null")  # fmt: skip


def test_progress_says_when_a_solve_is_compiling(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("LUGRE_JAX_CACHE", str(tmp_path))
    lock = tmp_path / "exported" / f"slots-{source_tag()}-0123.jaxexport.lock"
    lock.parent.mkdir()
    with open(lock, "a+") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)  # as `compiled.exported` holds it
        assert progress.compiling(lock.parent, source_tag())
        bar = progress.Progress(10, 0, True)
        deadline = time.monotonic() + 10
        while bar.bar.desc != progress.COMPILING and time.monotonic() < deadline:
            time.sleep(0.05)
        assert bar.bar.desc == progress.COMPILING
        fcntl.flock(handle, fcntl.LOCK_UN)
    assert not progress.compiling(lock.parent, source_tag())
    bar.update(3)
    assert bar.bar.desc == "sweep"
    bar.close()
    assert progress.COMPILING in capsys.readouterr().err


def test_sweep_names_the_solving_and_the_whole_run_rates(corner_sweeps, tmp_path, capsys):
    config = corner_sweeps[0].run["config_path"]
    assert cli.main(["sweep", config, "--out", str(tmp_path / "s"), "--no-progress",
                     "--no-plots"]) == 0  # fmt: skip
    line = capsys.readouterr().out.splitlines()[0]
    assert "members/s while solving" in line and "members/s over the whole run" in line
