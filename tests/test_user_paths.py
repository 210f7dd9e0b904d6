"""Paths a user gives, checked before any work: a file where a directory is needed and the
reverse, a parent that is a file, no permission. One line, exit 2 (`PathError` or the
command's own error in Python), nothing written; `lugre_jax.paths` on its own."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest

from lugre_jax import cli, paths
from lugre_jax.errors import UsageError

REPO = Path(__file__).resolve().parents[1]
SWEEP = """
[sweep]
method = "grid"
[params.m]
values = [40.0, 80.0]
[simulation]
t1 = 0.5
[execution]
workers = 0
"""


@pytest.fixture
def place(tmp_path):
    """tmp_path with a file `plain` and a directory `folder` in it."""
    (tmp_path / "plain").write_text("a user's file\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "sweep.toml").write_text(SWEEP)
    return tmp_path


def _listing(root: Path) -> list[tuple[str, int]]:
    return sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*"))


# (the command, given `place`; the words its one line holds). "plain/x" is under a file.
CASES = {
    "sweep --out a file": (["sweep", "{p}/sweep.toml", "--out", "{p}/plain"],
                           "exists and is not a directory"),
    "sweep --out under a file": (["sweep", "{p}/sweep.toml", "--out", "{p}/plain/out"],
                                 "its parent {p}/plain is a file"),
    "sweep config a directory": (["sweep", "{p}/folder", "--out", "{p}/out"],
                                 "is a directory, not a file"),
    "sweep TLS cert a directory": (["sweep", "{p}/sweep.toml", "--out", "{p}/out",
                                    "--scheduler", "tls://127.0.0.1:1", "--tls-cert",
                                    "{p}/folder"], "--tls-cert {p}/folder: is a directory"),
    "export --csv under a file": (["export", "{p}/done", "--csv", "{p}/plain/t.csv"],
                                  "its parent {p}/plain is a file"),
    "export --csv a directory": (["export", "{p}/done", "--csv", "{p}/folder"],
                                 "{p}/folder: is a directory"),
    "compare-sweeps --out a file": (["compare-sweeps", "{p}/done", "{p}/done", "--out",
                                     "{p}/plain"], "exists and is not a directory"),
    "simulate --out a directory": (["simulate", "--out", "{p}/folder"], "is a directory"),
    "simulate --plot under a file": (["simulate", "--plot", "{p}/plain/run.png"],
                                     "its parent {p}/plain is a file"),
    "reproduce --out a file": (["reproduce", "--out", "{p}/plain"], "exists and is not"),
    "classic --out under a file": (["classic", "lag", "--out", "{p}/plain/c"],
                                   "its parent {p}/plain is a file"),
    "compare --out a file": (["compare", "--out", "{p}/plain"], "exists and is not"),
    "design --out a file": (["design", str(REPO / "sweeps" / "calibrate_paper.toml"),
                             "--out", "{p}/plain"], "exists and is not a directory"),
}


@pytest.fixture(scope="module")
def done_sweep(tmp_path_factory):
    """A finished sweep for the readers' cases (two members, solved in this process)."""
    root = tmp_path_factory.mktemp("done")
    (root / "sweep.toml").write_text(SWEEP)
    assert cli.main(["sweep", str(root / "sweep.toml"), "--out", str(root / "done"),
                     "--no-progress", "--no-plots"]) == 0  # fmt: skip
    return root / "done"


@pytest.mark.parametrize("case", list(CASES))
def test_a_path_that_cannot_be_used_is_one_line_and_nothing_is_written(
        case, place, done_sweep, capsys):  # fmt: skip
    shutil.copytree(done_sweep, place / "done")
    args, expected = CASES[case]
    args = [a.format(p=place) for a in args]
    before = _listing(place)
    capsys.readouterr()
    assert cli.main(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    assert expected.format(p=place) in lines[0], lines[0]
    assert _listing(place) == before  # nothing written, nothing removed


def test_a_sweeps_table_that_is_a_directory_is_a_config_error(place, capsys):
    (place / "table.toml").write_text('[sweep]\nmethod = "table"\nfile = "folder"\n')
    assert cli.main(["sweep", str(place / "table.toml"), "--out", str(place / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "sweep.file" in err and "is a directory" in err
    assert not (place / "o").exists()


def test_the_python_api_checks_paths_too(place, done_sweep):
    from lugre_jax.experiments.classic import run as classic
    from lugre_jax.sweep.results import export_csv

    with pytest.raises(paths.PathError, match="is a file"):
        export_csv(done_sweep, place / "plain" / "t.csv")
    with pytest.raises(paths.PathError, match="exists and is not a directory"):
        classic("lag", place / "plain")
    assert issubclass(paths.PathError, UsageError)


def test_checks_answer_as_the_os_does(place):
    plain, folder = place / "plain", place / "folder"
    assert paths.output_file_problem(place / "new" / "deeper" / "f.csv") is None
    assert paths.output_file_problem(plain) is None  # overwritten
    assert paths.output_file_problem(folder) == "is a directory, not a file"
    assert paths.output_dir_problem(folder) is None
    assert paths.output_dir_problem(plain / "a" / "b").startswith(f"its parent {plain} is")
    assert paths.input_file_problem(plain) is None
    assert paths.input_file_problem(place / "missing") == "no such file"
    assert paths.input_file_problem(folder) == "is a directory, not a file"


def test_no_permission_is_refused(place, monkeypatch):
    """This process may run as root, which os.access answers yes for every write: the
    answer of a user without the permission is given to the check instead."""
    denied = {str(place / "plain"), str(place / "folder")}
    real = os.access
    monkeypatch.setattr(os, "access", lambda p, mode: str(p) not in denied and real(p, mode))
    assert paths.output_file_problem(place / "plain") == "cannot be written (permission denied)"
    assert paths.output_dir_problem(place / "folder") == "cannot write in it (permission denied)"
    assert "permission denied" in paths.output_dir_problem(place / "folder" / "new")
    assert paths.input_file_problem(place / "plain") == "cannot be read (permission denied)"
    with pytest.raises(paths.PathError, match="permission denied"):
        paths.check_output_file(place / "folder" / "t.csv", "CSV")
