"""`lugre_jax.design`: a design study from Python (calibrate, target, robust, bayes), its
result a `Design`."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from .. import runtime
from . import inputs


class Design:
    """A finished design study, as `design` returns it: `result` (design.json's contents:
    `kind`, `fitted`, `status`, ...; `design["fitted"]` reads it), `out` (the directory it
    wrote), `files` (what it wrote there: design.json, figures, a report) and `temporary`
    (whether `out` is removed at exit)."""

    def __init__(self, result: dict[str, Any], out: Path, files: tuple[Path, ...],
                 temporary: bool):  # fmt: skip
        self.result, self.out, self.files, self.temporary = result, out, files, temporary

    def __getitem__(self, key: str) -> Any:
        return self.result[key]

    def __repr__(self) -> str:
        fitted = ", ".join(f"{k} = {v:.6g}" for k, v in self.result.get("fitted", {}).items())
        where = f"{self.out} (temporary: removed at exit)" if self.temporary else f"{self.out}"
        return (f"<Design {self.result.get('kind')}: {fitted}; status "
                f"{self.result.get('status')}; {len(self.files)} files in {where}>")  # fmt: skip


def design(config: str | os.PathLike | dict[str, Any] | Any,
           out: str | os.PathLike | None = None, **overrides: Any) -> Design:  # fmt: skip
    """Run a design study, as `lugre-jax design` does.

    `config`: a TOML file's path, a dict of its tables or a loaded `DesignConfig`
    (`studies.design.load_design`); `out`: the output directory, None for a temporary
    one removed at exit; `**overrides`: config keys to replace, nested
    (`design={"draws": 300}`) or dotted (`**{"design.draws": 300}`), as `run_sweep`'s.

    Float64 and the compilation cache are set up in this process if they were not: the
    study solves here (`runtime.configure_once`).

    **Raises:** `ConfigError`, `InputError`, `PathError` (`lugre_jax.errors.UsageError`s)
    before anything is written.
    """
    runtime.configure_once()
    # Imported once configured: JAX (which this imports) then starts with the solver's
    # environment, in which the CLI compiled and exported its solves.
    from ..studies.design import DesignConfig, parse_design, run_design

    loaded, raw = inputs.parsed(config, overrides, DesignConfig, "design", parse_design)
    directory, temporary = inputs.output_dir(out, "design")
    try:
        run_design(loaded, directory, overrides=inputs.dotted(overrides), raw=raw)
    except BaseException:
        if temporary:
            inputs.remove(directory)
        raise
    result = json.loads((directory / "design.json").read_text())
    files = tuple(sorted(p for p in directory.rglob("*") if p.is_file()))
    return Design(result, directory, files, temporary)
