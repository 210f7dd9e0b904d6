"""What a Bayesian calibration says: the draws as ArviZ InferenceData (posterior.nc, SI
units), their summary (R-hat and bulk/tail ESS from ArviZ), the convergence problems,
the posterior predictive bands, and report/ (report.md, posterior.csv, trace.png,
pair.png, predictive.png).

The report shows every quantity in the unit people read (pressures in bar,
`model.names`), scaled by a power of 1000 named in the unit where four significant
digits would need an exponent (C in 1e-6 m^3/(s*Pa^0.5)); posterior.csv and design.json
keep SI values.
"""

from __future__ import annotations

import csv
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from ...model.names import unit, unit_for_people
from .config import BayesConfig
from .model import Solves
from .transforms import draws_by_name, log_jacobian, to_theta

R_HAT_LIMIT = 1.01
PREDICTIVE_DRAWS = 100  # posterior draws the predictive bands are solved for
SUMMARY_COLUMNS = ("mean", "sd", "q05", "q50", "q95", "r_hat", "ess_bulk", "ess_tail")


def units(config: BayesConfig) -> dict[str, str]:
    """The SI unit of every sampled quantity: a parameter's, or a noise sd's, which is its
    columns' (those of a group share one)."""
    out = {name: unit(name) for name in config.inferred}
    out.update({f"sd_{group}": unit(config.noise_columns(group)[0])
                for group in config.noise_inferred})  # fmt: skip
    return out


def shown_units(config: BayesConfig, medians: dict[str, float]) -> dict[str, tuple[str, float]]:
    """name → (unit, factor from SI) in which the report shows each sampled quantity."""
    out = {}
    for name, si in units(config).items():
        people, factor = unit_for_people(name) if name in config.inferred else (si, 1.0)
        value = abs(medians[name] * factor)
        if value and not 1e-3 <= value < 1e4:  # where '.4g' would print an exponent
            exponent = 3 * math.floor((math.log10(value) + 1) / 3)  # 3.6e-7 → 0.36 × 1e-6
            people = f"1e{exponent} {people}" if people != "-" else f"1e{exponent}"
            factor *= 10.0**-exponent
        out[name] = (people, factor)
    return out


def arviz():
    """ArviZ, imported without its announcement of a 1.0 refactor."""
    with warnings.catch_warnings():  # arviz 0.23 announces its 1.0 refactor at import
        warnings.simplefilter("ignore", FutureWarning)
        import arviz

    return arviz


def inference_data(config: BayesConfig, samples: dict[str, Any]):
    """The draws as ArviZ InferenceData (posterior, sample_stats, observed_data), in SI
    units, named in each variable's `units` attribute."""
    az = arviz()
    obs = config.observations
    posterior = draws_by_name(config, samples["z"])
    chains = samples["z"].shape[0]
    stats = {k: samples[k] for k in ("lp", "diverging", "n_steps", "tree_depth",
                                     "acceptance_rate", "energy")}  # fmt: skip
    stats["step_size"] = np.broadcast_to(samples["step_size"][:, None],
                                         samples["lp"].shape).copy()  # fmt: skip
    observed = {"value": obs.value, "column": obs.column, "condition": obs.condition}
    if np.isfinite(obs.time).any():
        observed["time"] = obs.time
    idata = az.from_dict(
        posterior=posterior, sample_stats=stats, observed_data=observed,
        dims={k: ["observation"] for k in observed},
        attrs={"observed_columns": ",".join(obs.columns), "chains": chains,
               "observed_units": ",".join(unit(c) for c in obs.columns)},
    )  # fmt: skip
    # SI values, each with its unit (az.summary rounds: docs/sensitivities.md says how
    # to read C, 3.6e-7, in it).
    for name, si in units(config).items():
        idata.posterior[name].attrs["units"] = si
    return idata


def summarize(config: BayesConfig, samples: dict[str, Any], idata) -> dict[str, Any]:
    az = arviz()
    draws = draws_by_name(config, samples["z"])
    r_hat = az.rhat(idata, method="rank")
    ess_bulk = az.ess(idata, method="bulk")
    ess_tail = az.ess(idata, method="tail")
    posterior = {}
    for name, values in draws.items():
        flat = values.ravel()
        q05, q50, q95 = np.quantile(flat, [0.05, 0.5, 0.95])
        posterior[name] = {
            "mean": float(flat.mean()), "sd": float(flat.std(ddof=1)), "q05": float(q05),
            "q50": float(q50), "q95": float(q95), "r_hat": float(r_hat[name]),
            "ess_bulk": float(ess_bulk[name]), "ess_tail": float(ess_tail[name]),
        }  # fmt: skip
    # The draw of highest posterior density in the parameters' own units (the sampler's
    # lp is in u, with the maps' log-Jacobians, which move its maximum).
    lp_theta = samples["lp"] - log_jacobian(config, samples["z"])
    best = np.unravel_index(np.argmax(np.where(np.isfinite(lp_theta), lp_theta, -np.inf)),
                            lp_theta.shape)  # fmt: skip
    return {
        "posterior": posterior,
        "max_posterior_draw": {name: float(values[best]) for name, values in draws.items()},
        "divergences": int(samples["diverging"].sum()),
    }


def convergence_problems(config: BayesConfig, summary: dict[str, Any]) -> list[str]:
    """What says the chains have not converged (R-hat > 1.01, divergences), each with
    what to change; empty when none."""
    worst = max(v["r_hat"] for v in summary["posterior"].values())
    problems = []
    if not worst <= R_HAT_LIMIT:
        problems.append(f"R-hat {worst:.3f} > {R_HAT_LIMIT} (largest over the parameters): "
                        f"the chains disagree; raise warmup (now {config.warmup}) and draws "
                        f"(now {config.draws}), or narrow the priors")  # fmt: skip
    if summary["divergences"]:
        problems.append(f"{summary['divergences']} divergent transitions: the sampler's "
                        f"step is too long where the posterior curves; raise target_accept "
                        f"(now {config.target_accept:g}, e.g. 0.95), or reparametrize / "
                        f"narrow the priors")  # fmt: skip
    return problems


def predictive(config: BayesConfig, samples: dict[str, Any]) -> dict[str, np.ndarray]:
    """Bands of every observation: the model's 5/50/95 % over posterior draws, and the
    posterior predictive 5/95 % (with the noise drawn)."""
    z = samples["z"].reshape(-1, samples["z"].shape[-1])
    rng = np.random.default_rng(config.seed)
    pick = z[rng.choice(len(z), min(PREDICTIVE_DRAWS, len(z)), replace=False)]
    d = len(config.priors)
    theta = np.stack([np.asarray(to_theta(p, pick[:, i])) for i, p in
                      enumerate(config.priors)], axis=1)  # fmt: skip
    # In batches of the sampler's: the solve it compiled serves (loaded from the
    # persistent cache here when the chains ran in other processes).
    solves = samples.get("solves") or Solves(config)
    batch = samples["batch"]
    padded = np.concatenate([theta, np.repeat(theta[-1:], -len(theta) % batch, axis=0)])
    values = np.concatenate([solves(padded[i:i + batch])[0]
                             for i in range(0, len(padded), batch)])[:len(theta)]  # fmt: skip
    obs = config.observations
    sd = np.empty((len(pick), len(obs.columns)))
    for i, column in enumerate(obs.columns):
        kind, value = config.noise[column]
        sd[:, i] = value
        if kind == "sd_prior":
            sd[:, i] = np.exp(pick[:, d + config.noise_inferred.index(config.noise_group(column))])
    noisy = values + rng.standard_normal(values.shape) * sd[:, obs.column]
    with warnings.catch_warnings():  # a draw whose gate is never reached: NaN, skipped
        warnings.simplefilter("ignore", RuntimeWarning)
        model = np.nanquantile(values, [0.05, 0.5, 0.95], axis=0)
        band = np.nanquantile(noisy, [0.05, 0.95], axis=0)
    return {"model": model, "predictive": band}


def write_report(config: BayesConfig, result: dict[str, Any], samples: dict[str, Any],
                 bands: dict[str, np.ndarray], report_dir: Path) -> Path:
    """report/: report.md (the summary table in the units people read), posterior.csv
    (the same in SI, with each row's unit) and the figures; returns report.md's path."""
    from . import plots  # matplotlib, imported where a figure is drawn, not with a config

    report_dir.mkdir(parents=True, exist_ok=True)
    posterior = result["posterior"]
    shown = shown_units(config, {name: s["q50"] for name, s in posterior.items()})
    draws = {name: values * shown[name][1]
             for name, values in draws_by_name(config, samples["z"]).items()}  # fmt: skip
    labels = {name: f"{name} [{shown[name][0]}]" for name in draws}
    plots.trace(draws, labels, report_dir / "trace.png")
    plots.pair(draws, samples["diverging"], labels, report_dir / "pair.png")
    observed = {c: unit_for_people(c) for c in config.observations.columns}
    plots.predictive(config.observations, bands, observed, report_dir / "predictive.png")
    si = units(config)
    with open(report_dir / "posterior.csv", "w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(("parameter", "unit", *SUMMARY_COLUMNS))
        for name, s in posterior.items():
            writer.writerow((name, si[name], *(repr(s[k]) for k in SUMMARY_COLUMNS)))
    lines = [
        "# Bayesian calibration",
        "",
        f"Config `{config.path}`, data `{config.data_source}` "
        f"({', '.join(f'{c} [{observed[c][0]}]' for c in config.observations.columns)}): "
        f"{config.chains} chains × ({config.warmup} warmup + {config.draws} draws), NUTS "
        "(BlackJAX).",
        "",
        f"**Status: {result['status']}**, {result['divergences']} divergences, "
        f"{result['gradient_evaluations']} gradient evaluations, "
        f"{result['sampling_seconds']:.1f} s sampling ({result['solve_seconds']:.1f} s of it "
        f"in the solves) + {result['compile_seconds']:.1f} s compile"
        + (f", the chains on {result['workers']} processes." if result["workers"]
           else " (the chains in one process)."),
        "",
    ]  # fmt: skip
    lines += [f"- {p}" for p in result["problems"]]
    if result["problems"]:
        lines.append("")
    lines += ["Each quantity in the unit of its row (SI values in posterior.csv, posterior.nc "
              "and design.json).", "",
              "| parameter | unit | mean | sd | 5 % | median | 95 % | R-hat | ESS bulk | "
              "ESS tail |", "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, s in posterior.items():
        people, f = shown[name]
        lines.append(f"| {name} | {people} | {f * s['mean']:.4g} | {f * s['sd']:.3g} | "
                     f"{f * s['q05']:.4g} | {f * s['q50']:.4g} | {f * s['q95']:.4g} | "
                     f"{s['r_hat']:.3f} | {s['ess_bulk']:.0f} | {s['ess_tail']:.0f} |")  # fmt: skip
    lines += ["", "![trace](trace.png)", "", "![pair](pair.png)", "",
              "Posterior predictive: the model's 90 % band over the posterior and the 90 % "
              "band of a new measurement (noise included), against the data.", "",
              "![predictive](predictive.png)", ""]  # fmt: skip
    path = report_dir / "report.md"
    path.write_text("\n".join(lines))
    return path
