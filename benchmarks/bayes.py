"""Bayesian calibration: NUTS through the solver against a gradient-free sampler, and the
coverage of its credible intervals on synthetic data.

    .venv/bin/python -m benchmarks.bayes [--config sweeps/bayes_paper.toml]
        [--chains 4 --warmup 500 --draws 1000] [--walkers 16] [--workers N] [--seeds S ...]
        [--out FILE.json]
    .venv/bin/python -m benchmarks.bayes --coverage [--repeats 20] [--first-seed 0]
        [--chains 4 --warmup 200 --draws 300] [--out FILE.json]

Speed (the default): the config's posterior sampled by NUTS (`studies.bayes.sample`:
compile first, then the timed run; the chains on `--workers` processes, by default one
per core: the wall is the slowest process's, `processes_seconds` the whole parallel part),
then the same log-density (its solve inlined, values
only) by emcee's affine-invariant ensemble (`emcee` from the `bench` extra, vectorized: one
batched solve per half of the walkers, as its stretch move proposes, in this process) for
as many likelihood evaluations as NUTS made gradient evaluations, timed after compiling
calls for both shapes. Reported per sampler: wall seconds,
evaluations, ESS (bulk, ArviZ) of the first inferred parameter (C in the paper's config)
and ESS per second; emcee's ESS from its walkers as chains after discarding the first half.

Coverage (`--coverage`): `--repeats` synthetic data sets (4 measurements each of two gate
times, from known C and Fc plus seeded noise of known sd), each sampled from the same
priors; reported per parameter how often the 90 % central credible interval holds the
true value, and how many repeats had R-hat ≤ 1.01 for every parameter and no divergence.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TRUE = {"C": 0.36e-6, "Fc": 70.0}
NOISE_SD = 0.004
GATES = ((0.005, 0.02), (0.02, 0.035))
SYNTHETIC = """
[design]
kind = "bayes"
data = "data.csv"
seed = {seed}
[design.infer.C]
dist = "lognormal"
median = 0.34e-6
sigma = 0.2
[design.infer.Fc]
dist = "truncnormal"
mean = 60.0
sd = 15.0
low = 10.0
high = 150.0
[design.noise]
t_gate0 = {{ sd = {sd} }}
t_gate1 = {{ sd = {sd} }}
[simulation]
t1 = 0.8
gates = [[0.005, 0.02], [0.02, 0.035]]
"""


def _overrides(config, args, seed=None):
    seed = config.seed if seed is None else seed
    return dataclasses.replace(config, chains=args.chains, warmup=args.warmup, draws=args.draws,
                               workers=args.workers, seed=seed)  # fmt: skip


def speeds(args) -> dict:
    """`speed` for each of `--seeds` (the chains' keys and starts, and the walkers'
    starts; emcee draws its moves from a generator of its own, unseeded): one run's ESS of
    4 chains is a noisy estimate, so the ratio reported is the median of the seeds'."""
    import os
    import statistics

    from lugre_jax.sweep.provenance import cpu_model

    runs = [speed(args, seed) for seed in args.seeds]
    if len(runs) == 1:
        out = runs[0]
    else:
        ratios = [r["ess_per_second_ratio"] for r in runs]
        out = {"seeds": args.seeds, "runs": runs, "ess_per_second_ratios": ratios,
               "ess_per_second_ratio_median": statistics.median(ratios)}  # fmt: skip
    return {**out, "cpu": cpu_model(), "cpus": os.cpu_count(),
            "load_average_end": os.getloadavg()}  # fmt: skip


def speed(args, seed=None) -> dict:
    import emcee
    import jax
    import numpy as np

    from lugre_jax.studies import bayes
    from lugre_jax.studies.design import load_design

    az = bayes.arviz()
    config = _overrides(load_design(args.config), args, seed)
    name = config.inferred[0]
    samples = bayes.sample(config)
    idata = bayes.inference_data(config, samples)
    summary = bayes.summarize(config, samples, idata)
    nuts = {
        "wall_seconds": samples["sampling_seconds"],
        "compile_seconds": samples["compile_seconds"],
        "workers": samples["workers"],
        # With workers: the parallel part's wall, the processes' start-up and compiles in.
        "processes_seconds": samples.get("processes_seconds"),
        "gradient_evaluations": samples["gradient_evaluations"],
        "member_solves": samples["member_solves"],
        "divergences": summary["divergences"],
        "convergence_problems": bayes.convergence_problems(config, summary),
        "posterior": summary["posterior"],
        "r_hat": summary["posterior"][name]["r_hat"],
        "ess_bulk": summary["posterior"][name]["ess_bulk"],
    }
    nuts["ess_per_second"] = nuts["ess_bulk"] / nuts["wall_seconds"]

    logdensity, _ = bayes.log_density(config, gradient=False)
    batched = jax.jit(jax.vmap(logdensity))
    walkers = args.walkers
    rng = np.random.default_rng(config.seed)
    starts = np.concatenate([bayes.initial_positions(config, rng)
                             for _ in range(-(-walkers // config.chains))])[:walkers]  # fmt: skip
    start = time.perf_counter()
    # Compiled for both shapes it is called with: the whole ensemble (its start) and each
    # half (emcee's stretch move proposes for one half of the walkers at a time).
    batched(starts).block_until_ready()
    batched(starts[: walkers // 2]).block_until_ready()
    compile_seconds = time.perf_counter() - start
    steps = max(nuts["gradient_evaluations"] // walkers, 2)
    sampler = emcee.EnsembleSampler(walkers, starts.shape[1],
                                    lambda z: np.asarray(batched(z)), vectorize=True)  # fmt: skip
    start = time.perf_counter()
    sampler.run_mcmc(starts, steps, progress=False)
    seconds = time.perf_counter() - start
    chain = sampler.get_chain()[steps // 2 :]  # (steps, walkers, dim): the second half
    theta = np.asarray(bayes.to_theta(config.priors[0], chain[..., 0])).T
    ess = float(az.ess(az.convert_to_dataset(theta), method="bulk")["x"])  # walkers as chains
    peer = {
        "wall_seconds": seconds,
        "compile_seconds": compile_seconds,
        "likelihood_evaluations": steps * walkers,
        "walkers": walkers,
        "acceptance": float(np.mean(sampler.acceptance_fraction)),
        "r_hat": float(az.rhat(az.convert_to_dataset(theta))["x"]),
        "ess_bulk": ess,
        "ess_per_second": ess / seconds,
    }
    return {
        "config": str(args.config),
        "seed": config.seed,
        "parameter": name,
        "chains": config.chains,
        "warmup": config.warmup,
        "draws": config.draws,
        "nuts": nuts,
        "emcee": peer,
        "ess_per_second_ratio": nuts["ess_per_second"] / peer["ess_per_second"],
    }


def coverage(args) -> dict:
    import numpy as np

    import lugre_jax as lj
    from lugre_jax.studies import bayes
    from lugre_jax.studies.design import load_design

    exact = lj.simulate(lj.Params(**TRUE), t1=0.8, gates=GATES, rtol=1e-10, atol=1e-10,
                        n_save=0).metrics  # fmt: skip
    covered = dict.fromkeys(TRUE, 0)
    converged, runs, solves = 0, [], None
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        for seed in range(args.first_seed, args.first_seed + args.repeats):
            rng = np.random.default_rng(1000 + seed)
            lines = ["t_gate0,t_gate1"] + [
                f"{exact['t_gate0'] + NOISE_SD * rng.standard_normal()!r},"
                f"{exact['t_gate1'] + NOISE_SD * rng.standard_normal()!r}"
                for _ in range(4)
            ]
            (root / "data.csv").write_text("\n".join(lines) + "\n")
            (root / "b.toml").write_text(SYNTHETIC.format(seed=seed, sd=NOISE_SD))
            config = _overrides(load_design(root / "b.toml"), args)
            # The same conditions every repeat: one compiled solve serves them all.
            solves = bayes.Solves(config) if solves is None else solves
            samples = bayes.sample(config, solves)
            summary = bayes.summarize(config, samples, bayes.inference_data(config, samples))
            post = summary["posterior"]
            inside = {n: post[n]["q05"] < v < post[n]["q95"] for n, v in TRUE.items()}
            ok = (
                all(p["r_hat"] <= bayes.R_HAT_LIMIT for p in post.values())
                and not summary["divergences"]
            )
            for n in TRUE:
                covered[n] += inside[n]
            converged += ok
            runs.append({"seed": seed, "inside": inside, "converged": ok,
                         "r_hat": {n: p["r_hat"] for n, p in post.items()},
                         "divergences": summary["divergences"],
                         "seconds": samples["sampling_seconds"]})  # fmt: skip
            print(json.dumps(runs[-1]), flush=True)
    return {"repeats": args.repeats, "first_seed": args.first_seed, "chains": args.chains,
            "warmup": args.warmup, "draws": args.draws, "covered": covered,
            "converged": converged, "runs": runs}  # fmt: skip


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=ROOT / "sweeps" / "bayes_paper.toml")
    parser.add_argument("--coverage", action="store_true")
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--first-seed", type=int, default=0, help="coverage: of the repeats")
    parser.add_argument("--chains", type=int, default=4)
    parser.add_argument("--warmup", type=int)
    parser.add_argument("--draws", type=int)
    parser.add_argument("--walkers", type=int, default=16)
    parser.add_argument("--seeds", type=int, nargs="+", help="speed: one run per seed (the "
                        "config's [design] seed by default), and the ratio's median")
    parser.add_argument("--workers", type=int, help="NUTS's processes ([design] workers; "
                        "default: one per core, at most one per chain; 0: this process)")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args(argv)
    if args.warmup is None:
        args.warmup = 200 if args.coverage else 500
    if args.draws is None:
        args.draws = 1000

    from lugre_jax import runtime

    runtime.configure()
    if args.seeds is None:
        args.seeds = [None]
    result = coverage(args) if args.coverage else speeds(args)
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
