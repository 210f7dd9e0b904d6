"""What the tangents cost in the Bayes sampler's solve: one call of the shipped study's
solve (`bayes.predictor`, the gate loop) for a batch of θ, values alone and with their
Jacobian in the first k inferred parameters (k = 1 ... all; the others held), alternating
rounds, medians.

    .venv/bin/python -m benchmarks.tangent_cost [--config sweeps/bayes_paper.toml]
        [--batch 2] [--rounds 5] [--calls 20] [--out FILE.json]

A gradient-free sampler pays the values' call, NUTS the call with every tangent: their
difference is what NUTS's ESS per second must win back (docs/sensitivities.md, "Bayesian
calibration"). θ is every prior's median.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _programs(config, dim: int):
    """{k: a compiled call of a batch of θ}: k = 0 values alone, else values and their
    Jacobian in θ[:k]."""
    import jax
    import jax.numpy as jnp

    from lugre_jax.studies import bayes

    predict = bayes.predictor(config)

    def with_tangents(k):
        def call(theta):
            def head(t):
                y = predict(jnp.concatenate([t, theta[k:]]))
                return y, y

            jacobian, values = jax.jacfwd(head, has_aux=True)(theta[:k])
            return values, jacobian

        return call

    programs = {0: jax.jit(jax.vmap(predict))}
    programs.update({k: jax.jit(jax.vmap(with_tangents(k))) for k in range(1, dim + 1)})
    return programs


def measure(args) -> dict:
    import jax
    import numpy as np

    from lugre_jax.studies.design import load_design
    from lugre_jax.sweep.provenance import cpu_model

    config = load_design(args.config)
    median = np.array([float(p.marginal().ppf(0.5)) for p in config.priors])
    theta = np.tile(median, (args.batch, 1))
    programs = _programs(config, len(median))
    for program in programs.values():  # compiled before timing
        jax.block_until_ready(program(theta))
    times: dict[int, list[float]] = {k: [] for k in programs}
    for _ in range(args.rounds):
        for k, program in programs.items():
            start = time.perf_counter()
            for _ in range(args.calls):
                jax.block_until_ready(program(theta))
            times[k].append((time.perf_counter() - start) / args.calls * 1e3)
    values_ms = statistics.median(times[0])
    rows = [{"tangents": k, "ms_per_call": statistics.median(t),
             "relative_to_values": statistics.median(t) / values_ms}
            for k, t in times.items()]  # fmt: skip
    return {"config": str(args.config), "inferred": list(config.inferred), "batch": args.batch,
            "rounds": args.rounds, "calls": args.calls, "rows": rows, "cpu": cpu_model(),
            "cpus": os.cpu_count(), "load_average_end": os.getloadavg()}  # fmt: skip


def main(argv=None) -> None:
    from lugre_jax import runtime

    runtime.configure()
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=ROOT / "sweeps" / "bayes_paper.toml")
    parser.add_argument("--batch", type=int, default=2, help="θ per call (a process's chains)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--calls", type=int, default=20, help="calls per round and program")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    result = measure(args)
    for row in result["rows"]:
        print(f"{row['tangents']} tangents: {row['ms_per_call']:.2f} ms per call "
              f"({row['relative_to_values']:.2f}× the values')")  # fmt: skip
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
