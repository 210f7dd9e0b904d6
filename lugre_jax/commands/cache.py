"""The cache of compiled solves ($LUGRE_JAX_CACHE, else ~/.cache/lugre_jax/jax_cache),
kept within $LUGRE_JAX_CACHE_MAX (default 2G) by removing what was used least recently."""

from __future__ import annotations

import time

from . import arguments


def add(sub) -> None:
    # `lugre_jax/cache.py` keeps the cache; this command shows and trims it.
    ca = arguments.command(sub, "cache", "the compilation cache: info, clear, prune", __doc__, run)
    ca.add_argument("action", choices=["info", "clear", "prune"],
                    help="info: size and entries by source version; clear: remove them all; "
                    "prune: keep only what the installed version uses")  # fmt: skip


def run(args) -> int:
    from .. import cache
    from ..runtime import cache_dir

    root = cache_dir()
    if root is None:
        print("the cache is off (LUGRE_JAX_CACHE=off)")
        return 0
    limit = cache.bound_bytes()
    if args.action == "clear":
        count, size = cache.clear(root) if root.is_dir() else (0, 0)
        print(f"removed {count} entries ({cache.human(size)}) from {root}")
        return 0
    if args.action == "prune":
        removed = cache.prune(root) if root.is_dir() else []
        print(f"removed {len(removed)} entries ({cache.human(sum(e.size for e in removed))}) "
              f"that version {cache.source_tag()} does not use from {root}")  # fmt: skip
        return 0
    _print_info(cache, root, limit)
    return 0


def _print_info(cache, root, limit: int | None) -> None:
    """The cache's size and bound, then its entries by source version, newest use first."""
    info = cache.summary(root)
    bound = "no bound" if limit is None else f"bound {cache.human(limit)}"
    print(f"{root}: {cache.human(info['bytes'])} ({bound}, {cache.MAX_VARIABLE})")
    if info["versions"]:
        print(f"{'version':<14} {'entries':>7} {'size':>10}  last used")
    notes = {info["installed"]: "the installed version", cache.OLDER: "before versions were "
             "named", cache.UNVERSIONED: "plain jit compiles", cache.SAMPLES: "Sobol points",
             cache.TEMPORARY: "being written, or left by a killed process"}  # fmt: skip
    for version, row in sorted(info["versions"].items(), key=lambda kv: -kv[1]["used"]):
        used = time.strftime("%Y-%m-%d %H:%M", time.localtime(row["used"]))
        note = f"  ({notes[version]})" if version in notes else ""
        print(f"{version:<14} {row['entries']:>7} {cache.human(row['bytes']):>10}  {used}{note}")
