"""Damaged files in a finished sweep's directory, trajectories included: every reader
(`report`, `export`, `compare-sweeps`, `lj.load`, `lj.open_trajectories`) names the file in
one line (exit 2, or the project's error in Python) and writes nothing; `--resume` solves
the members of a damaged trajectory part again, each member and each trajectory saved
exactly once, with an undamaged run's values."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

import lugre_jax as lj
from lugre_jax import cli
from lugre_jax.errors import UsageError

# Twelve members through 8 slots in segments of 2: several parts, each with its
# trajectories; all saved, with their sensitivities.
CONFIG = """
[sweep]
method = "grid"
[params.m]
values = [40.0, 70.0, 100.0, 120.0]
[params.C]
values = [3e-7, 5e-7, 8e-7]
[simulation]
t1 = 1.0
[sensitivity]
metrics = ["v_plateau"]
wrt = ["m", "C"]
[output]
times = { start = 0.0, stop = 1.0, step = 0.02 }
trajectories = "all"
variables = ["v", "p2"]
sensitivities = true
[execution]
workers = 0
width = 8
segment = 2
"""
MEMBERS = 12
HOWS = ["truncated", "empty", "garbage", "deleted", "directory"]


def _sweep(config: Path, out: Path, *extra: str) -> int:
    return cli.main(["sweep", str(config), "--out", str(out), "--no-progress", "--no-plots",
                     *extra])  # fmt: skip


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """(config, DIR, its table, its trajectories loaded): one sweep, copied by each test."""
    root = tmp_path_factory.mktemp("damaged")
    config = root / "sweep.toml"
    config.write_text(CONFIG)
    assert _sweep(config, root / "out") == 0
    parts = sorted((root / "out" / "parts").glob("*.parquet"))
    assert len(parts) >= 2  # a damaged part leaves others intact
    table = pd.read_parquet(root / "out" / "results.parquet")
    return config, root / "out", table, lj.open_trajectories(root / "out").load()


def _copy(finished, tmp_path: Path) -> Path:
    out = tmp_path / "out"
    shutil.copytree(finished[1], out)
    return out


def damage(path: Path, how: str) -> None:
    if how == "truncated":
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif how == "empty":
        path.write_bytes(b"")
    elif how == "garbage":
        path.write_bytes(b"member,v\n0,0.05\n" * 50)  # a user's CSV saved over it
    elif how == "deleted":
        path.unlink()
    else:
        path.unlink()
        path.mkdir()
        (path / "x").write_text("")


def _one_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in captured.err, captured.err
    return lines[0]


def _listed(out: Path) -> list[int]:
    """The members the trajectory files list, all files together."""
    return sorted(m for f in sorted((out / "trajectories").glob("*.parquet"))
                  for m in json.loads(pq.read_schema(f).metadata[b"lugre_jax.members"]))


@pytest.mark.parametrize("how", HOWS)
def test_a_damaged_trajectory_part_is_solved_again_on_resume(finished, tmp_path, capsys, how):
    config, _, table, reference = finished
    out = _copy(finished, tmp_path)
    part = sorted((out / "parts").glob("main-*.parquet"))[1]
    lost = pq.read_table(part, columns=["member"])["member"].to_pylist()
    damage(out / "trajectories" / part.name, how)
    capsys.readouterr()
    assert _sweep(config, out, "--resume") == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if line.strip()]
    assert len(warnings) == 1, captured.err
    assert str(out / "trajectories" / part.name) in warnings[0]
    assert "solved again" in warnings[0]
    assert "already solved" not in captured.out
    run = json.loads((out / "run.json").read_text())
    assert run["solved_this_run"] == len(lost)  # those members, and only those
    # Every member once in the table and once among the trajectories, as before.
    resumed = pd.read_parquet(out / "results.parquet")
    assert list(resumed["member"]) == list(range(MEMBERS))
    numeric = lambda t: t.drop(columns=["status", "pass"]).astype(float)  # noqa: E731
    np.testing.assert_allclose(numeric(resumed), numeric(table), rtol=1e-13)
    assert _listed(out) == list(range(MEMBERS))
    ds = lj.open_trajectories(out)
    for name in ("v", "p2", "d_v_d_m", "d_p2_d_C"):
        np.testing.assert_allclose(ds[name].values, reference[name].values, rtol=1e-13,
                                   equal_nan=True)  # fmt: skip


def test_a_file_in_place_of_the_trajectories_directory_is_solved_again(finished, tmp_path,
                                                                        capsys):  # fmt: skip
    config, _, _, reference = finished
    out = _copy(finished, tmp_path)
    shutil.rmtree(out / "trajectories")
    (out / "trajectories").write_text("not a directory")
    assert _sweep(config, out, "--resume") == 0
    assert "Traceback" not in capsys.readouterr().err
    assert (out / "trajectories.damaged").is_file()  # kept aside for a look
    assert _listed(out) == list(range(MEMBERS))
    np.testing.assert_allclose(lj.open_trajectories(out)["v"].values, reference["v"].values,
                               rtol=1e-13, equal_nan=True)  # fmt: skip
    assert _sweep(config, out, "--replace") == 0  # what was set aside is the sweep's own


def _readers(out: Path, tmp_path: Path):
    """(name, run it, what it would write) of each reader of a finished sweep."""
    csv, compared = tmp_path / "table.csv", tmp_path / "compared"
    return [
        ("report", lambda: cli.main(["report", str(out)]), out / "report"),
        ("export", lambda: cli.main(["export", str(out), "--csv", str(csv)]), csv),
        ("compare-sweeps", lambda: cli.main(["compare-sweeps", str(out), str(out), "--out",
                                            str(compared)]), compared),  # fmt: skip
    ]


# (the file, which readers read it: every one reads run.json and the table; only the
# report and open_trajectories read the trajectories)
FILES = {"run.json": True, "results.parquet": True,
         "trajectories/main-000000.parquet": False}  # fmt: skip


@pytest.mark.parametrize("how", HOWS)
@pytest.mark.parametrize("name", list(FILES))
def test_every_reader_names_a_damaged_file(finished, tmp_path, capsys, name, how):
    out = _copy(finished, tmp_path)
    damaged = out / name
    damage(damaged, how)
    capsys.readouterr()
    for reader, run, writes in _readers(out, tmp_path):
        if not FILES[name] and reader != "report":
            assert run() == 0, reader  # it reads no trajectory
            shutil.rmtree(writes) if writes.is_dir() else writes.unlink()
            capsys.readouterr()
            continue
        assert run() == 2, reader
        line = _one_line(capsys)
        assert str(damaged) in line, (reader, line)
        assert not writes.exists(), reader  # nothing written
    python = [lj.open_trajectories] + ([lj.load] if FILES[name] else [])
    if (name, how) == ("run.json", "deleted"):  # as a sweep not assembled yet: its parts
        assert list(lj.open_trajectories(out)["member"].values) == list(range(MEMBERS))
        python = [lj.load]
    for read in python:
        with pytest.raises(UsageError, match=str(damaged)):
            read(out)
    # --resume mends it: every member once, in the table and among the trajectories.
    config, _, table, _ = finished
    assert _sweep(config, out, "--resume") == 0
    assert "Traceback" not in capsys.readouterr().err
    assert list(lj.load(out)["member"]) == list(range(MEMBERS))
    assert _listed(out) == list(range(MEMBERS))
    assert cli.main(["report", str(out)]) == 0


def test_a_damaged_page_under_a_sound_footer_is_named_when_read(finished, tmp_path):
    """The footer lists the members, so the file opens; its values are read when computed,
    and a damaged page is named then, not pyarrow's error."""
    out = _copy(finished, tmp_path)
    path = out / "trajectories" / "main-000000.parquet"
    data = bytearray(path.read_bytes())
    footer = int.from_bytes(data[-8:-4], "little") + 8
    data[4 : len(data) - footer] = b"\xff" * (len(data) - footer - 4)
    path.write_bytes(bytes(data))
    with pytest.raises(UsageError, match=str(path)):
        lj.open_trajectories(out)["v"].values  # noqa: B018


def test_a_damaged_manifest_stops_resume_with_one_line(finished, tmp_path, capsys):
    config, *_ = finished
    out = _copy(finished, tmp_path)
    (out / "manifest.json").write_text('{"config_sha256": "ab')  # cut short
    before = sorted(p.name for p in (out / "parts").iterdir())
    capsys.readouterr()
    assert _sweep(config, out, "--resume") == 2
    line = _one_line(capsys)
    assert str(out / "manifest.json") in line and "damaged" in line
    assert sorted(p.name for p in (out / "parts").iterdir()) == before  # nothing moved
    # --replace starts it over.
    assert _sweep(config, out, "--replace") == 0
    assert _listed(out) == list(range(MEMBERS))


def test_damaged_json_of_the_global_indices_is_named_by_the_report(finished, tmp_path,
                                                                   capsys):  # fmt: skip
    out = _copy(finished, tmp_path)
    (out / "global_sensitivity.json").write_text("[1, 2")
    assert cli.main(["report", str(out)]) == 2
    assert str(out / "global_sensitivity.json") in _one_line(capsys)
    assert not (out / "report").exists()
