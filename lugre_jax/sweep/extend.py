"""Sweeps that grow: `--extend N` adds N members to a finished sweep of drawn points.

A Sobol or random sweep of n + N members starts with the n members of the sweep of n, so
an extended sweep is the same as a new one of n + N members, and only the N new members
are solved. A Latin hypercube is not the start of a larger one: its N new members are a
Latin hypercube of their own (`sampling.unit_blocks`), recorded in the config's
`extensions`. DIR's manifest then holds the grown config, so that a `--resume` of the
original file continues an interrupted extension (`held`).
"""

from __future__ import annotations

import dataclasses
import json

from . import sampling
from .config import DRAWN, ConfigError, SweepConfig
from .store import StoreError, SweepStore, atomic_write_json


def held(config: SweepConfig, store: SweepStore) -> SweepConfig:
    """`config` with the members of the sweep DIR holds, where that is `config` extended
    (its manifest's n and extensions); else `config` as it is."""
    if not store.manifest_path.exists():
        return config
    try:
        manifest = json.loads(store.manifest_path.read_text())
        sweep = manifest["config"]["sweep"]
        n = int(sweep["n"])
        extensions = tuple(int(k) for k in manifest["config"].get("extensions", ()))
    except (OSError, ValueError, KeyError, TypeError):
        return config  # not a manifest of ours: the store's checks say so
    if (n, extensions) == (config.n, config.extensions) or config.method not in DRAWN:
        return config
    grown = dataclasses.replace(config, n=n, extensions=extensions)
    return grown if grown.sha256() == manifest.get("config_sha256") else config


def grown(config: SweepConfig, store: SweepStore, added: int) -> SweepConfig:
    """The config of DIR's finished sweep of `config`, with `added` more members.

    Raises `ConfigError` for a design that cannot grow, `StoreError` where DIR holds no
    finished sweep of this config."""
    if config.method not in DRAWN:
        raise ConfigError(config.path, "sweep.method", f"{{extend}} adds drawn points "
                          f"({', '.join(DRAWN)}); method = '{config.method}' has a fixed set "
                          "of members")  # fmt: skip
    if config.sensitivity is not None and config.sensitivity.global_method:
        raise ConfigError(config.path, "sensitivity.global", "{extend} cannot grow a Saltelli "
                          "design (its blocks depend on N): start a sweep with a larger n, a "
                          "power of 2")  # fmt: skip
    if added < 1:
        raise StoreError(f"{{extend}} needs a number of members ≥ 1, got {added}")
    current = held(config, store)
    members = sampling.count(current)
    if not store.manifest_path.exists() or not store.run_path.exists():
        raise StoreError(f"{store.root} holds no finished sweep to extend (run it first)")
    manifest = store.manifest()
    if manifest.get("config_sha256") != current.sha256():
        raise StoreError(f"{store.root} holds a sweep of a different config; {{extend}} "
                         "needs the config it was run with")  # fmt: skip
    if not store.done(members).all():
        raise StoreError(f"{store.root} holds an unfinished sweep: complete it with "
                         "{resume} before extending it")  # fmt: skip
    extensions = current.extensions + ((added,) if config.method == "lhs" else ())
    return dataclasses.replace(current, n=current.n + added, extensions=extensions)


def record(store: SweepStore, before: SweepConfig, after: SweepConfig) -> None:
    """DIR's manifest made that of the grown sweep (under DIR's lock), with the sizes it
    had before each extension (`grown_from`, for the convergence table)."""
    previous = store.manifest()
    atomic_write_json(store.manifest_path, {
        "config_sha256": after.sha256(), "members": sampling.count(after),
        "config": after.resolved(),
        "grown_from": [*previous.get("grown_from", ()), sampling.count(before)],
    })  # fmt: skip


def stages(store: SweepStore) -> tuple[int, ...]:
    """The member counts DIR's sweep had before each extension (its manifest's history)."""
    try:
        manifest = json.loads(store.manifest_path.read_text())
    except (OSError, ValueError):
        return ()
    return tuple(int(k) for k in manifest.get("grown_from", ()))
