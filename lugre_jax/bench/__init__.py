"""`lugre-jax bench`: the project against its peers on the same members, in one run.

Sections: `solvers` (the engine, its variants and every peer, in this process),
`scaling` (real sweeps end to end: throughput against the number of members, workers and
chunk sizes, against CVODES on 2 processes), `startup` (compile cold and warm, and a
one-member CLI run, in fresh processes). `report` writes the tables. Timings are medians of
repeats on a shared, noisy machine: compare rows of one run, as ratios. `--quick` is a
smoke test (few members, one repeat) that checks every peer ran and gave finite errors.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from .members import T1, four_param_members

__all__ = ["T1", "four_param_members", "render", "run_bench"]


def run_bench(out_dir: str | Path, *, quick: bool = False, readme: str | Path | None = None,
              sections: tuple[str, ...] | None = None) -> dict:  # fmt: skip
    """Run the `sections` (default: all; with `quick`, the solvers only: the other two
    start fresh processes and compile cold, which no smoke test should wait for)."""
    from ..sweep.provenance import provenance

    if sections is None:
        sections = ("solvers",) if quick else ("solvers", "scaling", "startup")
    result = {"t1": T1, "quick": quick, "rows": []}
    cpu_before = _cpu_times()
    if "solvers" in sections:
        from .solvers import solver_rows

        result["rows"], result["sensitivity"], result["side_by_side"] = solver_rows(quick)
    if "scaling" in sections:
        from .scaling import scaling_rows

        result["scaling"] = scaling_rows(quick)
    if "startup" in sections:
        from .startup import startup_rows

        result["startup"] = startup_rows(quick)
    result.update(load_average=os.getloadavg(), cpu_steal_fraction=_steal(cpu_before),
                  **provenance())  # fmt: skip
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    render(out, readme)
    return result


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
    if result["rows"]:
        plots.work_precision(result["rows"], out / "work_precision.png")
    if "scaling" in result:
        plots.throughput(result["scaling"]["vs_members"], out / "throughput.png")
    (out / "bench.md").write_text(report.markdown(result))
    if readme is not None:
        report.update_readme(readme, result)
    return result
