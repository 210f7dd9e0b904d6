"""The gate loop (`solver/gate_loop.py`) against `diffeqsolve` (`member_metrics`) as the
Bayes sampler calls them: the shipped study's gate times for a batch of a few θ, values
alone (a gradient-free sampler's call) and with their Jacobian in the inferred parameters
(NUTS's call), alternating rounds, medians.

    .venv/bin/python -m benchmarks.gate_loop [--config sweeps/bayes_paper.toml]
        [--batches 1 2 4 8 16] [--rounds 5] [--calls 10] [--out FILE.json]

Both are compiled before timing; the values of the two are compared (their largest
difference is reported, with the Jacobians' largest relative one).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _programs(config, general: bool):
    """(values, values and Jacobian) of a batch of θ, compiled lazily per batch size, with
    the gate loop or (`general`) with `member_metrics`."""
    import jax

    from lugre_jax.studies import bayes

    predict = bayes.predictor(config, general=general)

    def with_jacobian(theta):
        jacobian, values = jax.jacfwd(lambda t: (lambda y: (y, y))(predict(t)),
                                      has_aux=True)(theta)  # fmt: skip
        return values, jacobian

    return jax.jit(jax.vmap(predict)), jax.jit(jax.vmap(with_jacobian))


def run(args) -> dict:
    import jax
    import numpy as np

    from lugre_jax.studies import bayes
    from lugre_jax.studies.design import load_design
    from lugre_jax.sweep.provenance import cpu_model

    config = load_design(args.config)
    programs = {"gate_loop": _programs(config, False), "diffeqsolve": _programs(config, True)}
    rng = np.random.default_rng(0)
    rows = []
    for batch in args.batches:
        z = np.concatenate([bayes.initial_positions(config, rng)
                            for _ in range(-(-batch // config.chains))])[:batch]  # fmt: skip
        theta = np.stack([np.asarray(bayes.to_theta(p, z[:, i]))
                          for i, p in enumerate(config.priors)], axis=1)  # fmt: skip
        for kind, index in (("values", 0), ("jacobian", 1)):
            compiled = {name: fns[index].lower(theta).compile() for name, fns in programs.items()}
            outputs = {name: jax.device_get(fn(theta)) for name, fn in compiled.items()}
            times = {name: [] for name in compiled}
            for r in range(args.rounds):  # alternating, the first one rotating
                order = list(compiled) if r % 2 == 0 else list(compiled)[::-1]
                for name in order:
                    for _ in range(args.calls):
                        start = time.perf_counter()
                        jax.block_until_ready(compiled[name](theta))
                        times[name].append(time.perf_counter() - start)
            row = {"batch": batch, "call": kind}
            for name, values in times.items():
                row[f"{name}_ms"] = 1e3 * statistics.median(values)
            row["ratio"] = row["diffeqsolve_ms"] / row["gate_loop_ms"]
            a, b = outputs["gate_loop"], outputs["diffeqsolve"]
            if kind == "values":
                row["max_value_difference"] = float(np.max(np.abs(a - b)))
            else:
                row["max_value_difference"] = float(np.max(np.abs(a[0] - b[0])))
                scale = np.maximum(np.abs(b[1]), 1e-300)
                row["max_jacobian_relative_difference"] = float(np.max(np.abs(a[1] - b[1]) / scale))
            print(json.dumps(row), flush=True)
            rows.append(row)
    return {"config": str(args.config), "rounds": args.rounds, "calls": args.calls,
            "rows": rows, "cpu": cpu_model(), "cpus": os.cpu_count(),
            "load_average_end": os.getloadavg()}  # fmt: skip


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=ROOT / "sweeps" / "bayes_paper.toml")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8, 16])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=10)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)

    from lugre_jax import runtime

    runtime.configure()
    result = run(args)
    text = json.dumps(result, indent=2)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
