"""Public names imported on first use (PEP 562), so importing a package stays cheap."""

from __future__ import annotations

import importlib
import sys


def lazy_getattr(package: str, names: dict[str, str]):
    """A module-level `__getattr__` for `package` that imports `name` from its submodule
    `names[name]` on first access, then keeps it as an ordinary attribute.

    No public name may be a submodule's name: importing that submodule would set the
    package attribute to the module (tests/test_cli.py checks).
    """

    def __getattr__(name: str):
        if name not in names:
            raise AttributeError(f"module '{package}' has no attribute '{name}'")
        value = getattr(importlib.import_module(f".{names[name]}", package), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__
