"""One table of defaults (`lugre_jax/defaults.py`): the API, the config parser, the CLI and
docs/sweeps.md all say what it holds."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import pytest

from lugre_jax import defaults
from lugre_jax.cli import build_parser
from lugre_jax.solver.settings import SolverSettings
from lugre_jax.sweep.config import Execution, parse_config

DOCS = Path(__file__).resolve().parents[1] / "docs" / "sweeps.md"
MINIMAL = {"params": {"m": {"low": 40.0, "high": 120.0}}, "sweep": {"n": 4}, "sensitivity": {}}


def _plain(value):
    """Tuples as lists: the docs write TOML (JSON-like) values."""
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _documented(heading: str) -> dict[str, object]:
    """`| key | type | default | meaning |` rows of the section `heading`: {key: default},
    for the defaults written as values (not words such as "required")."""
    text = DOCS.read_text()
    section = text[text.index(f"\n{heading}\n"):]
    section = re.split(r"\n###+ ", section[1:])[0]  # to the next heading, a subsection's too
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) != 4 or not cells[0].startswith("`") or cells[0] == "key":
            continue
        try:
            value = json.loads(cells[2].strip("`"))
        except ValueError:
            continue
        for key in re.findall(r"`(\w+)`", cells[0]):
            rows[key] = value
    return rows


def test_settings_fields_default_to_the_api_table():
    settings = SolverSettings()
    assert {f.name for f in dataclasses.fields(SolverSettings)} == set(defaults.API)
    for key, value in defaults.API.items():
        assert getattr(settings, key) == value, key


def test_a_config_file_starts_from_the_config_table():
    config = parse_config(MINIMAL)
    assert dataclasses.asdict(config.simulation) == defaults.CONFIG
    assert dataclasses.asdict(config.execution) == defaults.EXECUTION
    assert dataclasses.asdict(Execution()) == defaults.EXECUTION
    assert config.method == defaults.SWEEP["method"] and config.seed == defaults.SWEEP["seed"]
    assert config.sensitivity.metrics == defaults.SENSITIVITY["metrics"]


def test_simulate_command_defaults_are_the_api_table():
    args = build_parser().parse_args(["simulate"])
    for key in ("t1", "solver", "rtol", "atol", "friction"):
        assert getattr(args, key) == defaults.API[key], key


@pytest.mark.parametrize("heading, table", [
    ("### `[simulation]`", defaults.CONFIG), ("### `[execution]`", defaults.EXECUTION),
    ("### `[sweep]`", defaults.SWEEP), ("### `[sensitivity]`", defaults.SENSITIVITY),
])  # fmt: skip
def test_docs_state_the_table(heading, table):
    documented = _documented(heading)
    assert documented, f"no defaults read under {heading}"
    for key, value in documented.items():
        assert value == _plain(table[key]), key


def test_docs_name_every_difference_of_api_and_config():
    text = DOCS.read_text()
    section = text[text.index("#### Defaults: one table"):]
    section = section[: section.index("\n### ")]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip().strip("`") for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0] in defaults.API:
            rows[cells[0]] = (json.loads(cells[1]), json.loads(cells[2]))
    differ = {k for k in defaults.API if defaults.API[k] != defaults.CONFIG[k]}
    assert set(rows) == differ
    for key, (config, api) in rows.items():
        assert (config, api) == (defaults.CONFIG[key], defaults.API[key]), key
