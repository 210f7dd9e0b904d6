"""The package uses diffrax, lineax, equinox and optimistix through their public API only
(issue 28): a private module is free to change in any release, silently."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import lugre_jax

PRIVATE = re.compile(r"\b(diffrax|lineax|equinox|optimistix|eqx|lx|optx)\._\w")
PACKAGE = Path(lugre_jax.__file__).parent


def private_uses(text: str) -> list[str]:
    return [line.strip() for line in text.splitlines() if PRIVATE.search(line)]


def test_no_private_module_of_the_jax_stack_is_used():
    found = {str(path.relative_to(PACKAGE)): private_uses(path.read_text())
             for path in sorted(PACKAGE.rglob("*.py"))}  # fmt: skip
    assert {path: uses for path, uses in found.items() if uses} == {}


def test_the_check_finds_a_planted_private_import():
    planted = 'import diffrax._solver.runge_kutta as rk\nerrors = sys.modules["equinox._config"]'
    assert len(private_uses(planted)) == 2
    assert private_uses("from lineax import LU\nx = eqx.Module") == []


@pytest.mark.parametrize(("setting", "callbacks"), [("nan", False), ("raise", True)])
def test_equinox_checks_are_asked_not_read_from_its_config(setting, callbacks):
    """Before and after equinox's import, the answer is what `EQX_ON_ERROR` makes of
    `eqx.error_if` (a host callback under "raise", a select under "nan")."""
    code = ("from lugre_jax import compiled; before = compiled.equinox_checks_are_callbacks();"
            "import equinox; print(before, compiled.equinox_checks_are_callbacks())")
    env = {**os.environ, "EQX_ON_ERROR": setting}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, timeout=120).stdout.split()  # fmt: skip
    assert out == [str(callbacks)] * 2
