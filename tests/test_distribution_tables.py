"""One reader of distribution tables (`uq.tables`): the same table says the same thing
wherever a config gives it, as a sweep's `[params.NAME]`, as an uncertain input of a
robust design (a sweep's `[params]` too) or as a Bayes prior `[design.infer.NAME]`;
each message is the sweep's wording, written out below as the reference."""

import pytest

from lugre_jax.config_io import ConfigError
from lugre_jax.studies.design import load_design
from lugre_jax.sweep.config import load_config

SWEEP = """
[sweep]
method = "sobol"
n = 8
[params.NAME]
TABLE
"""
ROBUST = """
[design]
kind = "robust"
members = 64
[design.vars.C]
low = 2e-7
high = 5e-7
[design.objective]
target = { metric = "v_plateau", stat = "mean", value = 0.05 }
[params.NAME]
TABLE
[execution]
workers = 0
"""
BAYES = """
[design]
kind = "bayes"
[design.infer.NAME]
TABLE
[design.noise]
t_gate0 = { sd = 0.01 }
t_gate1 = { sd = 0.01 }
t_gate2 = { sd = 0.01 }
"""
# Where each config puts the table, and how it is read.
CONFIGS = {"sweep": (SWEEP, "params", load_config), "robust": (ROBUST, "params", load_design),
           "bayes": (BAYES, "design.infer", load_design)}  # fmt: skip

# (parameter, table, the key within the table ("" for the table), the message's start)
BAD = {
    "unknown dist": ("m", 'dist = "gauss"\nmean = 80.0\nsd = 8.0', "dist",
                     "unknown value 'gauss'; one of uniform, normal, lognormal, truncnormal, "
                     "triangular"),
    "a close name": ("m", 'dist = "lognorm"\nmedian = 80.0\nsigma = 0.1', "dist",
                     "unknown value 'lognorm' (did you mean 'lognormal'?)"),
    "missing key": ("m", 'dist = "normal"\nmean = 80.0', "sd",
                    "is missing (dist = 'normal' takes mean, sd)"),
    "another dist's key": ("m", 'dist = "lognormal"\nmedian = 80.0\nsigma = 0.1\nmode = 3.0',
                           "mode", "is not a key of dist = 'lognormal' (its keys: median, "
                           "sigma)"),
    "not a number": ("m", 'dist = "normal"\nmean = "80"\nsd = 8.0', "mean",
                     "must be a number, got '80'"),
    "not finite": ("m", 'dist = "normal"\nmean = 80.0\nsd = inf', "sd", "must be finite"),
    "sd <= 0": ("m", 'dist = "normal"\nmean = 80.0\nsd = 0.0', "sd", "must be positive, got 0"),
    "bounds reversed": ("m", 'dist = "truncnormal"\nmean = 80.0\nsd = 8.0\nlow = 90.0\n'
                        'high = 70.0', "", "low must be below high, got low = 90, high = 70"),
    "a log scale on a normal": ("m", 'dist = "normal"\nmean = 80.0\nsd = 8.0\nscale = "log"',
                                "scale", "is not a key of dist = 'normal'"),
    "a bad scale": ("m", 'dist = "uniform"\nlow = 60.0\nhigh = 90.0\nscale = "ln"', "scale",
                    "must be one of linear, log, got 'ln'"),
    "mass on m <= 0": ("m", 'dist = "normal"\nmean = 80.0\nsd = 40.0', "",
                       "puts a probability of 0.0228 on m ≤ 0, but m must be positive; use "
                       "dist = 'truncnormal' with low = 0 or above, or dist = 'lognormal'"),
    # A non-negative parameter may be 0: what is refused is below it, and said so.
    "mass on sigma1 < 0": ("sigma1", 'dist = "normal"\nmean = 0.1\nsd = 0.1', "",
                           "puts a probability of 0.159 on sigma1 < 0, but sigma1 must be "
                           "non-negative; use dist = 'truncnormal'"),
}  # fmt: skip


def _error(tmp_path, where: str, name: str, table: str) -> ConfigError:
    text, _, load = CONFIGS[where]
    path = tmp_path / f"{where}.toml"
    path.write_text(text.replace("NAME", name).replace("TABLE", table))
    with pytest.raises(ConfigError) as info:
        load(path)
    return info.value


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_table_gets_the_same_message_from_a_sweep_a_robust_study_and_a_prior(
        tmp_path, case):  # fmt: skip
    name, table, within, expected = BAD[case]
    for where, (_, prefix, _) in CONFIGS.items():
        error = _error(tmp_path, where, name, table)
        key = f"{prefix}.{name}" + (f".{within}" if within else "")
        assert error.key == key, (where, str(error))
        message = str(error).split(f": {key}: ", 1)[1]
        assert message.startswith(expected), (where, message)
        assert "\n" not in message


def test_a_good_table_loads_everywhere(tmp_path):
    """The baseline of the cases above: each config is refused for its table alone."""
    table = 'dist = "truncnormal"\nmean = 80.0\nsd = 8.0\nlow = 50.0\nhigh = 110.0'
    sweep = load_config(_write(tmp_path, SWEEP, table))
    robust = load_design(_write(tmp_path, ROBUST, table))
    bayes = load_design(_write(tmp_path, BAYES, table))
    (spec,) = sweep.params
    assert (spec.dist, spec.mean, spec.low) == ("truncnormal", 80.0, 50.0)
    assert robust.uncertainty.params == sweep.params
    assert bayes.priors[0].marginal == spec.marginal()


def _write(tmp_path, text: str, table: str):
    path = tmp_path / f"good{abs(hash(text))}.toml"
    path.write_text(text.replace("NAME", "m").replace("TABLE", table))
    return path
