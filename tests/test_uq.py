"""Uncertain inputs without solving: the members' distributions against scipy.stats, the
copula's rank correlations, the summary's intervals, and every bad input refused."""

import numpy as np
import pytest
import scipy.stats as st

from lugre_jax import cli
from lugre_jax.sweep import ConfigError, members
from lugre_jax.sweep.config import parse_config
from lugre_jax.uq import copula, summary

N = 4096

# (the [params.X] table, the same distribution in scipy.stats)
MARGINALS = {
    "normal": ({"dist": "normal", "mean": 80.0, "sd": 8.0}, st.norm(80.0, 8.0)),
    "lognormal": ({"dist": "lognormal", "median": 80.0, "sigma": 0.3},
                  st.lognorm(s=0.3, scale=80.0)),
    "truncnormal": ({"dist": "truncnormal", "mean": 80.0, "sd": 20.0, "low": 70.0, "high": 120.0},
                    st.truncnorm((70.0 - 80.0) / 20.0, (120.0 - 80.0) / 20.0, loc=80.0,
                                 scale=20.0)),
    "truncnormal far tail": ({"dist": "truncnormal", "mean": 80.0, "sd": 2.0, "low": 95.0,
                              "high": 96.0},
                             st.truncnorm(7.5, 8.0, loc=80.0, scale=2.0)),
    "triangular": ({"dist": "triangular", "low": 40.0, "mode": 60.0, "high": 120.0},
                   st.triang(c=0.25, loc=40.0, scale=80.0)),
    "uniform": ({"dist": "uniform", "low": 40.0, "high": 120.0}, st.uniform(40.0, 80.0)),
    "log-uniform": ({"dist": "uniform", "low": 40.0, "high": 120.0, "scale": "log"},
                    st.loguniform(40.0, 120.0)),
}  # fmt: skip


def config(params: dict, method: str = "sobol", n: int = N, **tables):
    return parse_config({"sweep": {"method": method, "n": n, "seed": 7}, "params": params,
                         **tables})  # fmt: skip


@pytest.mark.parametrize("method", ["sobol", "lhs", "random"])
@pytest.mark.parametrize("name", list(MARGINALS))
def test_members_follow_their_declared_distribution(name, method):
    table, reference = MARGINALS[name]
    m = members(config({"m": table}, method))["m"].to_numpy()
    assert st.kstest(m, reference.cdf).pvalue > 0.01
    if "low" in table:  # bounded distributions never leave their bounds
        assert m.min() >= table["low"] and m.max() <= table["high"]


def test_a_range_keeps_its_members_bit_for_bit():
    """`dist = "uniform"` is the same as no dist: the members of older sweeps stay."""
    plain = members(config({"m": {"low": 40.0, "high": 120.0}, "E": {"low": 3e7, "high": 1e9,
                                                                       "scale": "log"}}))
    named = members(config({"m": {"dist": "uniform", "low": 40.0, "high": 120.0},
                            "E": {"dist": "uniform", "low": 3e7, "high": 1e9, "scale": "log"}}))
    u = st.qmc.Sobol(d=2, scramble=True, seed=7).random(N)  # the design itself, from SciPy
    np.testing.assert_array_equal(plain["m"], 40.0 + u[:, 0] * 80.0)
    np.testing.assert_array_equal(plain.to_numpy(), named.to_numpy())
    assert (config({"m": {"low": 40.0, "high": 120.0}}).sha256()
            == config({"m": {"dist": "uniform", "low": 40.0, "high": 120.0}}).sha256())


PAIRED = {
    "m": {"dist": "normal", "mean": 80.0, "sd": 8.0},
    "E": {"dist": "lognormal", "median": 3e8, "sigma": 0.5},
    "C": {"dist": "truncnormal", "mean": 3.4e-7, "sd": 0.3e-7, "low": 2.8e-7, "high": 4.0e-7},
}


@pytest.mark.parametrize("rho", [0.6, -0.4, 0.9])
@pytest.mark.parametrize("method", ["sobol", "lhs"])
def test_correlated_inputs_have_the_declared_rank_correlation(rho, method):
    pairs = [["m", "E", rho], ["C", "E", -0.2]]
    table = members(config(PAIRED, method, correlation={"pairs": pairs}))
    assert st.spearmanr(table["m"], table["E"]).statistic == pytest.approx(rho, abs=0.03)
    assert st.spearmanr(table["C"], table["E"]).statistic == pytest.approx(-0.2, abs=0.03)
    assert abs(st.spearmanr(table["m"], table["C"]).statistic) < 0.06  # implied: small
    # The marginals are those declared, whatever the correlation.
    assert st.kstest(table["m"], st.norm(80.0, 8.0).cdf).pvalue > 0.01
    assert st.kstest(table["E"], st.lognorm(s=0.5, scale=3e8).cdf).pvalue > 0.01
    assert table["C"].min() >= 2.8e-7 and table["C"].max() <= 4.0e-7


def test_a_members_point_depends_on_its_own_unit_point_only():
    """The copula is pointwise: the first members of a longer sweep are the members of a
    shorter one (what --extend and --resume rely on)."""
    pairs = {"pairs": [["m", "E", 0.6]]}
    short = members(config(PAIRED, n=100, correlation=pairs))
    long = members(config(PAIRED, n=1000, correlation=pairs))
    np.testing.assert_array_equal(short.to_numpy(), long.head(100).to_numpy())


def test_spearman_pearson_relation_is_the_gaussian_copulas():
    rng = np.random.default_rng(0)
    for rho in (-0.8, 0.3, 0.7):
        r = copula.pearson_from_spearman(rho)
        z = rng.multivariate_normal([0, 0], [[1, r], [r, 1]], size=200_000)
        assert st.spearmanr(z[:, 0], z[:, 1]).statistic == pytest.approx(rho, abs=0.01)
        assert copula.spearman_from_pearson(r) == pytest.approx(rho, abs=1e-12)


def test_quantile_intervals_cover_at_their_level():
    """Order-statistic intervals of p05/p50/p95 and bootstrap intervals of mean and sd
    cover the true values of a lognormal in about 95 % of 200 samples of 400."""
    rng = np.random.default_rng(1)
    truth = st.lognorm(s=0.5)
    true = {"mean": truth.mean(), "sd": truth.std(), "p05": truth.ppf(0.05),
            "p50": truth.ppf(0.5), "p95": truth.ppf(0.95)}  # fmt: skip
    hits = dict.fromkeys(true, 0)
    for seed in range(200):
        entry = summary.describe({"y": truth.rvs(400, random_state=rng)}, seed=seed)["y"]
        for stat, value in true.items():
            lo, hi = entry[stat]["interval"]
            hits[stat] += lo <= value <= hi
    for stat, count in hits.items():
        # Binomial(200, 0.95) lies in 180..197 with probability > 0.99; a skewed
        # distribution's sd bootstrap under-covers a little (its known bias).
        assert 170 <= count <= 200, (stat, count)


def test_probability_counts_members_without_a_value():
    values = np.array([0.05, 0.05, 0.06, np.nan, np.nan])
    status = np.array(["ok", "ok", "ok", "end_of_stroke", "nonfinite"])
    p = summary.probability(values, 0.045, 0.055, status)
    assert p["probability"] == pytest.approx(2 / 3) and p["members"] == 3
    assert p["missing"] == {"end_of_stroke": 1, "nonfinite": 1}
    assert p["probability_missing_as_outside"] == pytest.approx(2 / 5)
    lo, hi = p["interval"]
    # Clopper-Pearson for 2 of 3, from the beta distribution (scipy.stats).
    assert lo == pytest.approx(st.beta.ppf(0.025, 2, 2)) and hi == pytest.approx(
        st.beta.ppf(0.975, 3, 1))


def _toml(params: str, extra: str = "", method: str = "sobol") -> str:
    return f'[sweep]\nmethod = "{method}"\nn = 16\n{params}\n{extra}'


NORMAL_M = '[params.m]\ndist = "normal"\nmean = 80.0\nsd = 8.0\n'
LOG_E = '[params.E]\ndist = "lognormal"\nmedian = 3e8\nsigma = 0.5\n'
BAD = {
    "unknown dist": ('[params.m]\ndist = "gauss"\nmean = 80.0\nsd = 8.0\n', "",
                     "params.m.dist: unknown value 'gauss'"),
    "missing key": ('[params.m]\ndist = "normal"\nmean = 80.0\n', "", "params.m.sd: is missing"),
    "extra key": ('[params.m]\ndist = "normal"\nmean = 80.0\nsd = 8.0\nlow = 1.0\n', "",
                  "params.m.low: is not a key of dist = 'normal'"),
    "sd <= 0": ('[params.m]\ndist = "normal"\nmean = 80.0\nsd = 0.0\n', "",
                "params.m.sd: must be positive"),
    "sigma <= 0": ('[params.E]\ndist = "lognormal"\nmedian = 3e8\nsigma = -1.0\n', "",
                   "params.E.sigma: must be positive"),
    "low >= high": ('[params.m]\ndist = "truncnormal"\nmean = 80.0\nsd = 8.0\nlow = 90.0\n'
                    'high = 70.0\n', "", "low must be below high"),
    "mode outside": ('[params.m]\ndist = "triangular"\nlow = 40.0\nmode = 130.0\nhigh = 120.0\n',
                     "", "params.m.mode: must lie in [low, high]"),
    "non-physical normal": ('[params.m]\ndist = "normal"\nmean = 80.0\nsd = 40.0\n', "",
                            "on m ≤ 0, but m must be positive; use dist = 'truncnormal'"),
    "distribution on a grid": (NORMAL_M, "", "distributions are for the methods that draw "
                               "points (random, lhs, sobol), not method = 'grid'"),
    "correlation of a fixed name": (NORMAL_M, '[correlation]\npairs = [["m", "C", 0.5]]\n',
                                    "correlation.pairs: 'C' is not a varied parameter"),
    "correlation of 1": (NORMAL_M + LOG_E, '[correlation]\npairs = [["m", "E", 1.0]]\n',
                         "must lie in (-1, 1)"),
    "not positive definite": (
        NORMAL_M + LOG_E + '[params.C]\nlow = 2e-7\nhigh = 4e-7\n',
        '[correlation]\npairs = [["m", "E", 0.9], ["m", "C", 0.9], ["E", "C", -0.9]]\n',
        "not form a positive definite matrix"),
    "malformed pairs": (NORMAL_M + LOG_E, '[correlation]\npairs = [["m", "E"]]\n',
                        "correlation.pairs: must be a non-empty list of [name, name, rho]"),
    "global with correlation": (
        NORMAL_M + LOG_E,
        '[correlation]\npairs = [["m", "E", 0.5]]\n[sensitivity]\nglobal = "sobol"\n',
        "Sobol indices assume independent inputs"),
    "spec on an unknown metric": (NORMAL_M, "[spec.v_plateu]\nlow = 0.04\n",
                                  "spec.v_plateu: unknown value 'v_plateu' (did you mean "
                                  "'v_plateau'?)"),
    "spec reversed": (NORMAL_M, "[spec.v_plateau]\nlow = 0.06\nhigh = 0.04\n",
                      "spec.v_plateau: low must be below high"),
    "spec without bounds": (NORMAL_M, "[spec.v_plateau]\n", "spec.v_plateau: needs low, high"),
}  # fmt: skip


@pytest.mark.parametrize("case", list(BAD))
def test_bad_uncertain_input_exits_2_with_one_line(tmp_path, capsys, case):
    params, extra, expected = BAD[case]
    path = tmp_path / "bad.toml"
    path.write_text(_toml(params, extra, "grid" if "grid" in case else "sobol"))
    out = tmp_path / "out"
    assert cli.main(["sweep", str(path), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(path) in err and expected in err, err
    assert not out.exists()


def test_config_error_names_the_key():
    with pytest.raises(ConfigError) as info:
        config({"m": {"dist": "lognormal", "median": -1.0, "sigma": 0.2}})
    assert info.value.key == "params.m.median"
