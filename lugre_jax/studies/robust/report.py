"""A robust design's result (design.json), its report text and figures."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ...solver.columns import derivative_name
from ...uq import summary as uq_summary
from .. import verdicts
from .config import Objective, RobustConfig
from .statistics import estimate


def members_needed(inside: float, target: float, members: int) -> int:
    """Common members for which the 95 % half-width of the in-sample probability is below
    half its margin over the target (at least twice as many as now), a power of 2."""
    margin = max(inside - target, 0.0025)
    need = 1.96**2 * max(inside * (1 - inside), target * (1 - target)) / (margin / 2) ** 2
    return 1 << max(int(math.ceil(need)), 2 * members).bit_length()


def summarize(config, problem, best, iterates, message, held_out, solved, seconds) -> dict:
    """design.json's content: the status and its note, the design, in and out of sample."""
    obj = config.objective
    names = config.names
    validation_constraints = []
    for c in config.constraints:
        p = uq_summary.probability(held_out[c.metric], c.low, c.high)
        validation_constraints.append({
            "metric": c.metric, "target": c.probability,
            "probability": p["probability_missing_as_outside"],
            "interval": p["interval_missing_as_outside"],
            "without_value": int((~np.isfinite(held_out[c.metric])).sum()),
            "verdict": verdicts.chance(p["probability_missing_as_outside"],
                                       p["interval_missing_as_outside"], c.probability),
        })  # fmt: skip
    met_in_sample = problem.feasible(best)
    met_out = all(v["verdict"] != verdicts.NOT_MET for v in validation_constraints)
    if not met_in_sample:
        status = "infeasible"
        note = ("no design within the bounds meets every constraint on the common members: "
                "the best found is the one closest to meeting them")  # fmt: skip
    elif not met_out:
        status = "constraint_not_met_out_of_sample"
        worst = min(range(len(config.constraints)),
                    key=lambda j: validation_constraints[j]["probability"]
                    - config.constraints[j].probability)  # fmt: skip
        c = config.constraints[worst]
        suggested = members_needed(best["exact_probabilities"][worst], c.probability,
                                   config.members)  # fmt: skip
        note = (f"P({c.metric} in spec) out of sample is "
                f"{validation_constraints[worst]['probability']:.3f} < {c.probability:g}: the "
                f"common members overstate it; try members = {suggested}")  # fmt: skip
    elif uncertain := [v for v in validation_constraints
                       if v["verdict"] == verdicts.MET_IN_ESTIMATE]:  # fmt: skip
        status = "met_in_estimate"
        note = "; ".join(f"P({v['metric']} in spec) out of sample is {v['probability']:.3f} "
                         f"[{v['interval'][0]:.3f}, {v['interval'][1]:.3f}] ≥ {v['target']:g}: "
                         f"{verdicts.MET_IN_ESTIMATE}" for v in uncertain)  # fmt: skip
    else:
        status = "ok"
        note = ("every constraint is met out of sample, with 95 % confidence"
                if config.constraints else "no constraint to meet")  # fmt: skip
    grad = best["statistic_gradient"]
    flags = verdicts.at_bounds(best["design"], {v.name: (v.low, v.high) for v in config.variables},
                               dict(zip(names, _objective_gradient(config, best), strict=True)),
                               objective=_objective_text(obj))  # fmt: skip
    if flags:
        note += "; " + verdicts.bounds_note(flags)
    return {
        "kind": "robust",
        "status": status,
        "note": note,
        "at_bounds": flags,
        "design": best["design"],
        "fitted": best["design"],
        "objective": {"sense": obj.sense, "metric": obj.metric, "stat": obj.stat,
                      "target": obj.value, "value": best["statistic"]},  # fmt: skip
        "constraints": [{"metric": c.metric, "low": c.low, "high": c.high,
                         "target": c.probability, "probability": e,
                         "probability_smoothed": p}
                        for c, e, p in zip(config.constraints, best["exact_probabilities"],
                                           best["probabilities"], strict=True)],  # fmt: skip
        "validation": {"members": config.validation_members, "seed": config.seed + 1,
                       "objective": estimate(held_out[obj.metric], obj.stat, config.seed),
                       "constraints": validation_constraints},  # fmt: skip
        "sensitivities": {name: {"d_statistic": float(g), "elasticity": _elasticity(
            g, best["design"][name], best["statistic"])}
            for name, g in zip(names, grad, strict=True)},  # fmt: skip
        "iterations": iterates,
        "evaluations": len(problem.evaluations),
        "members": config.members,
        "members_solved": solved,
        "optimizer": message,
        "wall_seconds": seconds,
    }


def _objective_text(obj: Objective) -> str:
    if obj.sense == "target":
        return f"the distance of the {obj.stat} of {obj.metric} to {obj.value:g}"
    return f"the {obj.stat} of {obj.metric}"


def _objective_gradient(config: RobustConfig, best: dict) -> np.ndarray:
    """d(objective)/d(variable) in the variables' units: the statistic's gradient, or, for
    a target, that of the squared relative distance to it (what SLSQP minimises)."""
    obj, grad = config.objective, np.asarray(best["statistic_gradient"], dtype=float)
    if obj.sense == "target":
        return 2 * (best["statistic"] - obj.value) / obj.value**2 * grad
    return grad


def _elasticity(gradient: float, value: float, statistic: float) -> float | None:
    return float(gradient * value / statistic) if statistic else None


def write_report(config: RobustConfig, result: dict, start: dict, design: dict,
                 out: Path) -> None:  # fmt: skip
    """OUT/report.md and its figures: `start` and `design` are the members' columns there."""
    from ... import plots
    from ...model.names import label, unit_for_people

    def quantity(name: str, value) -> str:  # '0.0003 m^3', '3 bar': in the unit people read
        if value is None:
            return "–"
        shown, factor = unit_for_people(name)
        return f"{value * factor:.5g} {shown}".rstrip(" -")

    out.mkdir(parents=True, exist_ok=True)
    obj, val = result["objective"], result["validation"]
    plots.design_convergence(result["iterations"], [c.probability for c in config.constraints],
                             out / "convergence.png",
                             objective=f"{obj['stat']} of {label(obj['metric'])}",
                             factor=unit_for_people(obj["metric"])[1])  # fmt: skip
    lines = [f"# Robust design: {config.path}", "",
             f"Status: **{result['status']}**: {result['note']}.", ""]  # fmt: skip
    lines += [f"- **{flag['text']}**" for flag in result.get("at_bounds", ())]
    lines += ([""] if result.get("at_bounds") else []) + [
        "| design variable | unit | start | design | bounds |", "|---|---|---|---|---|"]
    for v in config.variables:
        shown, factor = unit_for_people(v.name)
        lines.append(f"| {v.name} | {shown} | {v.start * factor:.5g} | "
                     f"{result['design'][v.name] * factor:.5g} | "
                     f"[{v.low * factor:.4g}, {v.high * factor:.4g}] |")  # fmt: skip
    lo, hi = val["objective"]["interval"]
    lines += ["", f"Objective: {obj['sense']} the {obj['stat']} of {label(obj['metric'])}"
              + (f" (target {quantity(obj['metric'], obj['target'])})"
                 if obj["target"] is not None else "")
              + f": {quantity(obj['metric'], obj['value'])} on the {config.members} common "
              f"members; {quantity(obj['metric'], val['objective']['value'])} "
              f"[{quantity(obj['metric'], lo)}, {quantity(obj['metric'], hi)}] on "
              f"{val['members']} new members (95 % interval).", "",
              "| constraint | target | in sample | out of sample (95 % interval) | verdict |",
              "|---|---|---|---|---|"]  # fmt: skip
    for c, v in zip(result["constraints"], val["constraints"], strict=True):
        band = " and ".join(f"{s} {quantity(c['metric'], b)}"
                            for s, b in (("≥", c["low"]), ("≤", c["high"]))
                            if b is not None)  # fmt: skip
        lo, hi = v["interval"]
        lines.append(f"| P({c['metric']} {band}) | {c['target']:g} | {c['probability']:.4f} | "
                     f"{v['probability']:.4f} [{lo:.4f}, {hi:.4f}] | {v['verdict']} |")  # fmt: skip
    lines += ["", "Probabilities are fractions of the members [-]; a constraint is met with "
              "confidence where its whole interval clears the target.", "",
              "![convergence](convergence.png)", ""]  # fmt: skip
    shown = dict.fromkeys([obj["metric"], *(c.metric for c in config.constraints)])
    for metric in shown:
        limits = [(c.low, c.high) for c in config.constraints if c.metric == metric]
        low, high = limits[0] if limits else (None, None)
        png = plots.before_after(start[metric], design[metric],
                                 out / f"before_after_{metric}.png", metric=metric, low=low,
                                 high=high)  # fmt: skip
        lines += [f"![{metric}]({png.name})", ""]
    lines += ["Sensitivity of the objective's statistic to each design variable at the design "
              "(exact, through the solver):", "", "| variable | d statistic / d variable | "
              "unit | elasticity [-] |", "|---|---|---|---|"]  # fmt: skip
    for name, s in result["sensitivities"].items():
        e = "–" if s["elasticity"] is None else f"{s['elasticity']:.4g}"
        per, factor = unit_for_people(derivative_name(obj["metric"], name))
        lines.append(f"| {name} | {s['d_statistic'] * factor:.4g} | {per} | {e} |")
    lines += ["", f"{result['members_solved']} members solved in {result['evaluations']} "
              f"evaluations, {result['wall_seconds']:.1f} s."]  # fmt: skip
    (out / "report.md").write_text("\n".join(lines) + "\n")
