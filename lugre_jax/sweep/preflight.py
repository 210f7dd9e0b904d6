"""A sweep's pre-flight: every check that can refuse it (the config's members, the output
directory, the size, the extend/resume/replace combination), before anything is written
or started.

`run_sweep` plans first, and so does the CLI where it must reach out to a cluster: a
refusal costs nothing and leaves DIR as it was.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import InputError
from . import extend as extend_mod
from . import sampling
from .config import SweepConfig
from .size import Sizing, check_size
from .store import SweepStore


@dataclasses.dataclass(frozen=True)
class Plan:
    """What a sweep will do, checked: `config` as it runs (extended, or with the members
    DIR's sweep has), `before` the finished sweep's config that `extend` grows (else
    None), `resume` whether DIR's members are kept, `discard` whether DIR's sweep is to be
    removed (`store.discard`, once DIR is locked)."""

    config: SweepConfig
    store: SweepStore
    members: int
    sizing: Sizing
    resume: bool
    discard: bool
    before: SweepConfig | None = None

    def check_members(self) -> None:
        """Generate every member once and refuse a non-physical one (`sampling.check`);
        apart, so that a caller may do it while its workers start."""
        sampling.check(self.config)


def plan(config: SweepConfig, out_dir: str | Path, *, resume: bool = False,
         replace: bool = False, extend: int = 0, check_members: bool = True) -> Plan:  # fmt: skip
    """Check a sweep of `config` into `out_dir` (`run_sweep`'s arguments); write nothing.

    Raises `ConfigError` (bad or non-physical members), `SizeError` (too large for this
    machine), `StoreError` (DIR unusable, or not holding what `resume` or `extend` needs)
    and `InputError` (`extend` with `resume` or `replace`). `check_members=False` leaves
    the members to `Plan.check_members`.
    """
    if extend and (resume or replace):
        raise InputError("{extend} continues a finished sweep: without {resume} or {replace}")
    store = SweepStore(out_dir)
    before = None
    if extend:
        before = extend_mod.held(config, store)
        config = extend_mod.grown(config, store, extend)
    elif resume:
        config = extend_mod.held(config, store)
    members = sampling.count(config)
    sizing = check_size(config, members, out_dir)
    if before is None:
        discard = store.check(config.sha256(), members, resume=resume, replace=replace)
    else:
        discard = store.check(before.sha256(), sampling.count(before), resume=True)
    if config.output is not None:
        config.output.saved(members, config.path)  # refuses members the sweep does not have
    kept = (resume or extend != 0) and not discard
    checked = Plan(config, store, members, sizing, resume=kept, discard=discard, before=before)
    if check_members:
        checked.check_members()
    return checked
