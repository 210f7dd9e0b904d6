"""Malformed configs and tables, thrown at the config loader and at `lugre-jax sweep`
(property-based, hypothesis): each is refused with exit 2 and one line naming the problem,
no traceback, and nothing is written."""

import math
import string
import tempfile
from pathlib import Path

import hypothesis.strategies as st
import pytest
from hypothesis import HealthCheck, given, settings

from lugre_jax import cli
from lugre_jax.sweep import config as sweep_config
from lugre_jax.sweep import sampling
from lugre_jax.sweep.size import SizeError, check_size

VALID = {
    "sweep": {"method": "sobol", "n": 8, "seed": 0},
    "params": {"m": {"low": 40.0, "high": 120.0},
               "E": {"low": 3e7, "high": 1e9, "scale": "log"}},
    "base": {"C": 0.35e-6},
    "simulation": {"t1": 0.5, "rtol": 1e-6, "solver": "FusedKvaerno3", "friction": "lugre",
                   "gates": [[0.01, 0.02]]},
    "execution": {"workers": 0, "width": 8, "segment": 8, "order": "cost"},
    "sensitivity": {"metrics": ["v_plateau"], "wrt": ["m"]},
}  # fmt: skip
# Every key whose value is checked, by where it lies in the config.
NUMBERS = [("sweep", "n"), ("sweep", "seed"), ("params.m", "low"), ("params.m", "high"),
           ("params.E", "low"), ("base", "C"), ("simulation", "t1"), ("simulation", "rtol"),
           ("execution", "workers"), ("execution", "width"), ("execution", "segment")]
STRINGS = [("sweep", "method"), ("params.E", "scale"), ("simulation", "solver"),
           ("simulation", "friction"), ("execution", "order")]
LISTS = [("simulation", "gates"), ("sensitivity", "metrics"), ("sensitivity", "wrt")]
LEVELS = ["", "sweep", "params", "params.m", "base", "simulation", "execution", "sensitivity"]


def _table(config: dict, where: str) -> dict:
    for part in where.split(".") if where else []:
        config = config[part]
    return config


def _copy(config):
    return {k: _copy(v) for k, v in config.items()} if isinstance(config, dict) else config


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf") if math.isinf(
            value) else repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f'"{k}" = {_toml_value(v)}' for k, v in value.items()) + "}"
    return repr(value)


def to_toml(config: dict, prefix: str = "") -> str:
    tables = {k: v for k, v in config.items() if isinstance(v, dict)}
    scalars = {k: v for k, v in config.items() if k not in tables}
    lines = [f'"{k}" = {_toml_value(v)}' for k, v in scalars.items()]
    out = ([f"[{prefix}]"] if prefix and (scalars or not tables) else []) + lines
    text = "\n".join(out) + ("\n" if out else "")
    for k, v in tables.items():
        text += to_toml(v, f"{prefix}.{k}" if prefix else k)
    return text


names = st.text(string.ascii_letters + "_", min_size=1, max_size=12)
junk = st.one_of(
    st.text(max_size=8), st.booleans(), st.lists(st.integers(), max_size=3),
    st.dictionaries(names, st.integers(), max_size=2), st.just(float("nan")),
    st.just(float("inf")), st.just(-float("inf")), st.just(10**18), st.just(-(10**18)),
    st.just(1e308), st.just(""),
)


@st.composite
def malformed(draw) -> dict:
    """The valid config with one thing broken."""
    config = _copy(VALID)
    kind = draw(st.sampled_from(["unknown key", "bad number", "bad string", "bad list",
                                 "missing table", "not a table"]))  # fmt: skip
    if kind == "unknown key":
        level = draw(st.sampled_from(LEVELS))
        name = draw(names.filter(lambda n: n not in _table(VALID, level)))
        _table(config, level)[name] = draw(st.integers(0, 5))
    elif kind == "bad number":
        where, key = draw(st.sampled_from(NUMBERS))
        value = draw(st.one_of(
            st.text(max_size=5), st.booleans(), st.lists(st.floats(), max_size=2),
            st.just(float("nan")), st.just(float("inf")), st.just(-float("inf")),
            st.just(10**18) if (where, key) in (("sweep", "n"), ("execution", "width"))
            else st.just(-(10**18)),
        ))  # fmt: skip
        _table(config, where)[key] = value
    elif kind == "bad string":
        where, key = draw(st.sampled_from(STRINGS))
        _table(config, where)[key] = draw(st.one_of(
            st.just(""), st.integers(), st.floats(allow_nan=True), st.booleans(),
            names.map(lambda n: "x" + n)))  # fmt: skip
    elif kind == "bad list":
        where, key = draw(st.sampled_from(LISTS))
        _table(config, where)[key] = draw(st.one_of(
            st.just([]) if key != "gates" else st.just([[0.02, 0.01]]), st.text(max_size=4),
            st.lists(st.just(float("nan")), min_size=1, max_size=2), st.just([[]]),
            st.just([[0.01, 1e9]]) if key == "gates" else st.just(["nope"]),
        ))  # fmt: skip
    elif kind == "missing table":
        del config[draw(st.sampled_from(["sweep", "params"]))]
    else:
        where = draw(st.sampled_from(["sweep", "params", "simulation", "execution",
                                      "sensitivity", "params.m"]))  # fmt: skip
        parent, _, name = where.rpartition(".")
        _table(config, parent)[name] = draw(junk.filter(lambda v: not isinstance(v, dict)))
    return config


def _loader_refuses(path, out) -> None:
    """The Python API refuses it too: reading the config, or sizing and checking its
    members (before anything is allocated or written)."""
    with pytest.raises((sweep_config.ConfigError, SizeError)):
        config = sweep_config.load_config(path)
        check_size(config, sampling.count(config), out)
        sampling.check(config)


def _assert_refused(argv, tmp_path, capsys, before):
    code = cli.main(argv)
    captured = capsys.readouterr()
    assert code == 2, (argv, captured.err)
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lugre-jax: error: "), captured.err
    assert "Traceback" not in captured.err + captured.out
    assert sorted(tmp_path.rglob("*")) == before  # nothing written


FUZZ = settings(max_examples=120, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


def test_the_valid_config_is_valid(tmp_path):
    path = tmp_path / "sweep.toml"
    path.write_text(to_toml(VALID))
    config = sweep_config.load_config(path)
    assert config.n == 8 and config.varied == ("m", "E")


@FUZZ
@given(config=malformed())
def test_malformed_configs_are_refused_in_one_line(config, tmp_path, capsys):
    where = Path(tempfile.mkdtemp(dir=tmp_path))  # tmp_path is shared by the examples
    path = where / "sweep.toml"
    path.write_text(to_toml(config))
    _loader_refuses(path, where / "out")
    before = sorted(tmp_path.rglob("*"))
    _assert_refused(["sweep", str(path), "--out", str(where / "out"), "--no-progress"],
                    tmp_path, capsys, before)  # fmt: skip


@FUZZ
@given(text=st.text(max_size=200))
def test_arbitrary_text_is_refused_or_parsed(text, tmp_path, capsys):
    """Any file at all: a config, or one line and exit 2."""
    where = Path(tempfile.mkdtemp(dir=tmp_path))
    path = where / "sweep.toml"
    path.write_text(text)
    try:
        sweep_config.load_config(path)
    except sweep_config.ConfigError:
        before = sorted(tmp_path.rglob("*"))
        _assert_refused(["sweep", str(path), "--out", str(where / "out")], tmp_path, capsys,
                        before)  # fmt: skip


cells = st.one_of(st.just("nan"), st.just("inf"), st.just(""), st.just("abc"),
                  st.just("1e400"), st.just("-5"))


@FUZZ
@given(column=st.sampled_from(["m", "E", "C", "bogus", ""]), cell=cells,
       rows=st.integers(0, 3))  # fmt: skip
def test_malformed_tables_are_refused_in_one_line(column, cell, rows, tmp_path, capsys):
    """A table sweep whose CSV has a bad cell, an unknown, repeated or empty column, or
    no good rows."""
    where = Path(tempfile.mkdtemp(dir=tmp_path))
    good = [f"{v},3.5e-7" for v in ("50.0", "80.0", "110.0")[:rows]]
    (where / "points.csv").write_text("\n".join([f"{column},C", *good, f"{cell},3.5e-7"]) + "\n")
    path = where / "sweep.toml"
    path.write_text('[sweep]\nmethod = "table"\nfile = "points.csv"\n[execution]\nworkers = 0\n')
    _loader_refuses(path, where / "out")
    before = sorted(tmp_path.rglob("*"))
    _assert_refused(["sweep", str(path), "--out", str(where / "out"), "--no-progress"],
                    tmp_path, capsys, before)  # fmt: skip
