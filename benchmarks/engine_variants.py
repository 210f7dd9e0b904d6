"""Members/s and accuracy of the engine's solver variants, in this process, same members.

    .venv/bin/python -m benchmarks.engine_variants [--members 1024]

Four-parameter members (the first N of `sweeps/four_params.toml`), t1 = 1.5 s, ordered and
chunked as the engine does, one warm process (no worker start-up): solver, tolerance,
step-size control and chunk size. Accuracy: worst relative error of v(t1) against CVODES
at rtol = atol = 1e-11 (independent tight reference). This is how the sweep defaults
(Kvaerno3, rtol 1e-6, PI 0.3/0.3, chunk 256) were chosen.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

VARIANTS = [
    {"solver": "Kvaerno3", "rtol": 1e-6, "pcoeff": 0.0, "icoeff": 1.0},
    {"solver": "Kvaerno3", "rtol": 1e-6},
    {"solver": "Kvaerno3", "rtol": 3e-6},
    {"solver": "Kvaerno3", "rtol": 1e-5},
    {"solver": "Kvaerno3", "rtol": 1e-6, "chunk": 128},
    {"solver": "Kvaerno3", "rtol": 1e-6, "chunk": 512},
    {"solver": "Kvaerno5", "rtol": 1e-6},
]


def _padded(values, n, size):
    return {k: np.concatenate([x, np.repeat(x[-1:], size - n)]) for k, x in values.items()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--members", type=int, default=1024)
    args = parser.parse_args(argv)

    from lugre_jax import runtime

    runtime.configure()
    import lugre_jax as lj
    from lugre_jax.peers import cvodes
    from lugre_jax.solver.batch import run_batch, stack
    from lugre_jax.sweep import load_config, members
    from lugre_jax.sweep.chunks import plan

    table = members(load_config("sweeps/four_params.toml")).iloc[: args.members]
    names = ["m", "C", "E", "sigma0"]
    reference = cvodes.solve_members({k: table[k].to_numpy() for k in names}, t1=1.5,
                                     rtol=1e-11, atol=1e-11)["v_end"]  # fmt: skip
    for variant in VARIANTS:
        variant = dict(variant)
        size = variant.pop("chunk", 256)
        tol = variant.pop("rtol")
        settings = lj.SolverSettings(t1=1.5, rtol=tol, atol=tol, n_save=0, max_steps=4096,
                                     **variant)  # fmt: skip
        chunks = plan(table, lj.Params(), size, order="cost")

        run_batch(
            stack(_padded(chunks[0].values, len(chunks[0].members), size)), settings
        )  # compile
        v = np.empty(len(table))
        start = time.perf_counter()
        for c in chunks:
            out = run_batch(stack(_padded(c.values, len(c.members), size)), settings)
            v[c.members] = np.asarray(out["v_plateau"])[: len(c.members)]
        elapsed = time.perf_counter() - start
        error = float(np.nanmax(np.abs(v / reference - 1)))
        print(
            json.dumps(
                {
                    **variant,
                    "rtol": tol,
                    "chunk": size,
                    "members_per_s": len(table) / elapsed,
                    "err_vs_reference_max": error,
                }
            )
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
