"""`lugre-jax bench`: the project against its peers on the same members, in one run.

Sections:
- `endtoend`: whole processes as a user waits for them, `lugre-jax sweep` against the
  CVODES peer script on 2 processes, plain and with sensitivities, 1,000 to 10,000
  members; and 1 worker against 2;
- `startup`: whole processes, cold and warm caches: `--help`, `simulate`, `steady`, and
  sweeps after a change of a numeric setting;
- `solvers`: one process of the engine (slot loop and chunks) against every peer, with
  accuracy, the sensitivity cost and the lockstep.

`report` writes the tables. Timings are medians of alternating repeats on a shared, noisy
machine: compare rows of one run, as ratios. `--quick` is a smoke test (few members, one
repeat) of every section that checks every peer ran and gave finite errors.
"""

from __future__ import annotations

import datetime
import importlib
import json
import os
from pathlib import Path

from ..errors import InputError
from .members import T1, four_param_members

__all__ = ["SECTIONS", "T1", "four_param_members", "render", "run_bench"]

SECTIONS = ("endtoend", "startup", "solvers")


def run_bench(out_dir: str | Path, *, quick: bool = False, readme: str | Path | None = None,
              sections: tuple[str, ...] | None = None) -> dict:  # fmt: skip
    """Run the `sections` (default: all) and write DIR/bench.json, bench.md and plots.

    Some sections only: the other sections of DIR/bench.json (a full run's) are kept."""
    from ..sweep.provenance import provenance

    sections = SECTIONS if sections is None else sections
    unknown = set(sections) - set(SECTIONS)
    if unknown:
        raise InputError(f"unknown bench sections {sorted(unknown)}; choose from {SECTIONS}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "bench.json"
    # Rerunning some sections of a full run keeps the others (each says when it ran).
    result = {}
    if not quick and set(sections) != set(SECTIONS) and path.exists():
        result = json.loads(path.read_text())
        if result.get("quick"):
            result = {}
    result.update(t1=T1, quick=quick)
    result["sections"] = [s for s in SECTIONS if s in result or s in sections]
    runners = {"endtoend": ".endtoend:endtoend_rows", "startup": ".startup:startup_rows",
               "solvers": ".solvers:solver_rows"}  # fmt: skip
    for section in sections:
        cpu_before = _cpu_times()
        module, name = runners[section].split(":")
        rows = getattr(importlib.import_module(module, __name__), name)
        result[section] = rows(quick)
        ran = {"finished": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
               "load_average": os.getloadavg(), "cpu_steal_fraction": _steal(cpu_before)}
        result.setdefault("ran", {})[section] = ran
        # Written after each section: a section that fails loses only itself.
        result.update(load_average=ran["load_average"],
                      cpu_steal_fraction=ran["cpu_steal_fraction"], cpu_flags=_cpu_flags(),
                      **provenance())  # fmt: skip
        path.write_text(json.dumps(result, indent=2) + "\n")
    render(out, readme)
    return result


def _cpu_flags() -> list[str] | None:
    """The CPU's vector-instruction flags that XLA's code generation and CVODES's build can
    use (AVX, FMA, AVX2, AVX-512), from /proc/cpuinfo; None where it cannot be read."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].split()
                return sorted(f for f in flags if f in ("avx", "fma", "avx2")
                              or f.startswith("avx512"))  # fmt: skip
    except OSError:
        pass
    return None


def _cpu_times() -> list[int] | None:
    """The machine's CPU time counters (Linux's /proc/stat: user, nice, system, idle,
    iowait, irq, softirq, steal), or None where there are none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:9]
        return [int(f) for f in fields] if len(fields) == 8 else None
    except (OSError, IndexError, ValueError):
        return None


def _steal(before: list[int] | None) -> float | None:
    """The fraction of the CPU time since `before` that the hypervisor gave to other
    virtual machines ("steal"): on a shared VM, what makes rows of one run disagree."""
    after = _cpu_times()
    if before is None or after is None:
        return None
    spent = [a - b for a, b in zip(after, before, strict=True)]
    return spent[7] / sum(spent) if sum(spent) else None


def render(out_dir: str | Path, readme: str | Path | None = None) -> dict:
    """bench.md, the plots and (given `readme`) the README table, from DIR/bench.json."""
    from .. import plots
    from . import report

    out = Path(out_dir)
    result = json.loads((out / "bench.json").read_text())
    if "solvers" in result:
        plots.work_precision(result["solvers"], out / "work_precision.png")
    if "endtoend" in result:
        plots.end_to_end(result["endtoend"], out / "end_to_end.png")
    (out / "bench.md").write_text(report.markdown(result))
    if readme is not None:
        report.update_readme(readme, result)
    return result
