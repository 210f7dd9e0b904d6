"""The benchmark's members: the four-parameter ranges of the main job,
`sweeps/four_params.toml` (their one definition), as configs (TOML files both the project
and the CVODES peer read) and as arrays."""

from __future__ import annotations

import time
import tomllib
from pathlib import Path

import numpy as np

T1 = 1.5
MAIN_JOB = Path(__file__).resolve().parents[2] / "sweeps" / "four_params.toml"
# {name: {"low", "high"[, "scale"]}}: the main job's [params] (the bench runs in a checkout)
RANGES: dict[str, dict] = tomllib.loads(MAIN_JOB.read_text())["params"]
WRT = tuple(RANGES)  # the sensitivity sweeps' parameters


def config_text(n: int, *, sensitivity: bool = False, t1: float = T1, method: str = "sobol",
                execution: dict | None = None, simulation: dict | None = None,
                metrics: tuple[str, ...] = ("v_plateau",)) -> str:  # fmt: skip
    """A sweep config of `n` members over the ranges (d `metrics` / d `WRT` if asked), with
    `simulation` and `execution` keys beside t1."""
    lines = ["[sweep]", f'method = "{method}"', f"n = {n}", "seed = 0"]
    for name, spec in RANGES.items():
        lines += ["", f"[params.{name}]", f"low = {spec['low']!r}", f"high = {spec['high']!r}"]
        if "scale" in spec:
            lines.append(f'scale = "{spec["scale"]}"')
    lines += ["", "[simulation]", f"t1 = {t1!r}", *(f"{k} = {v!r}" for k, v in
                                                  (simulation or {}).items())]  # fmt: skip
    if execution:
        lines += ["", "[execution]", *(f"{k} = {v!r}" for k, v in execution.items())]
    if sensitivity:
        quoted = ", ".join(f'"{p}"' for p in WRT)
        listed = ", ".join(f'"{m}"' for m in metrics)
        lines += ["", "[sensitivity]", f"metrics = [{listed}]", f"wrt = [{quoted}]"]
    return "\n".join(lines).replace("'", '"') + "\n"


def output_text(t1: float, times: int, which: int | str, sensitivities: bool = False) -> str:
    """An `[output]` table: x, v, p2 and F of `which` members ("all" or a count) on a grid
    of `times` points over [0, t1]."""
    which = f'"{which}"' if isinstance(which, str) else which
    return ("\n[output]\n"
            f"times = {{ start = 0.0, stop = {t1!r}, step = {t1 / (times - 1)!r} }}\n"
            f'variables = ["x", "v", "p2", "F"]\ntrajectories = {which}\n'
            f"sensitivities = {'true' if sensitivities else 'false'}\n")  # fmt: skip


def write_config(directory: Path, n: int, name: str | None = None, **options) -> Path:
    """`config_text(n, **options)` as DIRECTORY/NAME.toml (by default named by its size)."""
    name = name or f"sweep-{n}{'-sens' if options.get('sensitivity') else ''}"
    path = Path(directory) / f"{name}.toml"
    path.write_text(config_text(n, **options))
    return path


def sweep_config(n: int, method: str = "sobol", **execution):
    """A sweep over the ranges at the sweep defaults (t1 = T1), as a `SweepConfig`."""
    import tomllib

    from ..sweep.config import parse_config

    return parse_config(tomllib.loads(config_text(n, method=method, execution=execution)))


def four_param_members(n: int, method: str = "sobol") -> dict[str, np.ndarray]:
    """The members of `sweep_config(n, method)`: {name: (n,) array}."""
    from ..sweep.sampling import members

    table = members(sweep_config(n, method))
    return {k: table[k].to_numpy() for k in RANGES}


def median_time(fn, repeats: int, warmup: bool = True) -> tuple[float, object]:
    """Median wall time of `fn()` over `repeats` calls (after one warm-up call), and the
    last result."""
    out = fn() if warmup else None
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times)), out


def alternate(fns, rounds: int, *, rotate: bool = False) -> list[list]:
    """Each of `fns` once per round, in turn, for `rounds` rounds, so that a change of the
    machine's load between rounds weighs on all of them: one list of results per function.
    `rotate`: each round starts one function later (none always runs first, or after the
    same one)."""
    out = [[] for _ in fns]
    for turn in range(rounds):
        order = list(range(len(fns)))
        if rotate:
            order = order[turn % len(fns):] + order[:turn % len(fns)]
        for i in order:
            out[i].append(fns[i]())
    return out
