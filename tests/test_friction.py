"""The friction models: smooth at v = 0, consistent with each other and with the cylinder."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import lugre_jax as lj
from lugre_jax.model import cylinder, friction

CANUDAS_1995 = friction.FrictionParams()  # the standard set of the 1995 paper
# Velocities through zero (inside the regularization width too) and up to gross sliding.
VELOCITIES = np.concatenate([[0.0, 1e-12, -1e-12, 1e-9, -1e-9], np.geomspace(1e-7, 1.0, 15)])
VELOCITIES = np.concatenate([VELOCITIES, -VELOCITIES[5:]])
PARAM_SETS = {"canudas1995": CANUDAS_1995, "table1": lj.Params()}


@pytest.mark.parametrize("set_name", list(PARAM_SETS))
@pytest.mark.parametrize("model_name", list(friction.MODELS))
def test_models_finite_with_finite_gradients(model_name, set_name):
    model, p = friction.get(model_name), PARAM_SETS[set_name]
    v = jnp.asarray(VELOCITIES)
    for z_frac in (0.0, 0.5, -1.0):  # bristles relaxed, half and fully deflected
        z = jnp.full_like(v, z_frac * p.Fs / p.sigma0)
        for fn in (model.force, model.rate):
            assert np.all(np.isfinite(fn(v, z, p)))
            dv, dz = jax.vmap(jax.jacfwd(fn, argnums=(0, 1)), in_axes=(0, 0, None))(v, z, p)
            assert np.all(np.isfinite(dv)) and np.all(np.isfinite(dz))
            # Gradients with respect to every parameter too (sensitivities, design).
            dp = jax.jacfwd(lambda q, fn=fn, z=z: fn(v, z, q))(p)
            for name in friction._FIELDS:
                assert np.all(np.isfinite(getattr(dp, name))), name


def test_registry_names_and_state_sizes():
    assert set(friction.MODELS) == {"coulomb", "stribeck", "dahl", "lugre"}
    for name, model in friction.MODELS.items():
        assert model.name == name
        assert isinstance(model, friction.FrictionModel)
    assert {n: m.state_size for n, m in friction.MODELS.items()} == {
        "coulomb": 0,
        "stribeck": 0,
        "dahl": 1,
        "lugre": 1,
    }
    # Stateless models ignore z and never move it.
    for name in ("coulomb", "stribeck"):
        model = friction.get(name)
        assert model.force(0.3, 123.0, CANUDAS_1995) == model.force(0.3, 0.0, CANUDAS_1995)
        assert model.rate(0.3, 123.0, CANUDAS_1995) == 0.0


def test_unknown_model_name_suggests_closest():
    with pytest.raises(ValueError, match="did you mean 'lugre'"):
        friction.get("luGre2")
    with pytest.raises(ValueError, match="known: coulomb, stribeck, dahl, lugre"):
        friction.get("zzz")


@pytest.mark.parametrize("set_name", list(PARAM_SETS))
def test_lugre_steady_state_is_stribeck(set_name):
    # dz/dt = 0 gives σ0·z = g(v)·sign(v), written here with the exact |v| and g; then
    # F = g(v)·sign(v) + σ2·v. The models use |v|_reg, which is |v|·(1 + b) with
    # b = (v_reg/v)²/2; b reaches g through the Stribeck exponent amplified by at most
    # k = 1 + n·(Fs − Fc)/Fc. Hence the bounds below (factor 2 of margin, plus rounding).
    p = PARAM_SETS[set_name]
    speed = np.geomspace(1e4 * p.v_reg, 1.0, 25)
    v = np.concatenate([speed, -speed])
    g = p.Fc + (p.Fs - p.Fc) * np.exp(-((np.abs(v) / p.vs) ** p.n))
    z_ss = g * np.sign(v) / p.sigma0
    force_exact = g * np.sign(v) + p.sigma2 * v
    b = 0.5 * (p.v_reg / v) ** 2
    k = 1 + p.n * (p.Fs - p.Fc) / p.Fc
    rate_bound = 2 * k * b * np.abs(v) + 1e-14 * np.abs(v)
    force_bound = (2 * k * b + 1e-13) * np.abs(force_exact)
    lugre, model = friction.LuGre(), friction.Stribeck()
    assert np.all(np.abs(lugre.rate(v, z_ss, p)) <= rate_bound)
    err_lugre = np.abs(lugre.force(v, z_ss, p) - force_exact)
    assert np.all(err_lugre <= force_bound + p.sigma1 * rate_bound)
    assert np.all(np.abs(model.force(v, 0.0, p) - force_exact) <= force_bound)
    # The two models agree with each other just as closely.
    assert np.all(
        np.abs(lugre.force(v, z_ss, p) - model.force(v, 0.0, p))
        <= 2 * force_bound + p.sigma1 * rate_bound
    )


def test_coulomb_tends_to_sign_function():
    p = CANUDAS_1995
    v = np.geomspace(1e-6, 1.0, 13)  # ≥ 1000·v_reg
    for sign in (1.0, -1.0):
        force = np.asarray(friction.Coulomb().force(sign * v, 0.0, p))
        assert np.allclose(force, sign * (p.Fc + p.sigma2 * v), rtol=1e-6, atol=0)


@settings(deadline=None, max_examples=40)
@given(
    v=st.floats(-1.0, 1.0, allow_nan=False),
    z_frac=st.floats(-1.0, 1.0, allow_nan=False),
    sigma0=st.floats(1e3, 1e7),
)
def test_dahl_is_lugre_without_stiction_and_damping(v, z_frac, sigma0):
    lugre_like = friction.FrictionParams(sigma0=sigma0, sigma1=0.0, Fs=1.0, Fc=1.0)
    z = z_frac * lugre_like.Fc / sigma0
    dahl, lugre = friction.Dahl(), friction.LuGre()
    assert np.isclose(dahl.rate(v, z, lugre_like), lugre.rate(v, z, lugre_like), rtol=1e-12)
    assert np.isclose(dahl.force(v, z, lugre_like), lugre.force(v, z, lugre_like), rtol=1e-12)


def test_passivity_warning_for_1995_set_only():
    message = friction.passivity_warning(CANUDAS_1995)
    assert message is not None
    # σ2·Fc/(Fs − Fc) = 0.4·1/0.5 = 0.8 N·s/m against σ1 = √1e5 ≈ 316 N·s/m.
    assert "sigma1 = 316.228" in message and "0.8 N*s/m" in message
    assert friction.passivity_warning(lj.Params()) is None  # 0.1 < 30·56/124 ≈ 13.5
    # At the bound exactly it is still passive; just above, not; equal Fs and Fc never warn.
    at_bound = friction.FrictionParams(sigma1=0.8)
    assert friction.passivity_warning(at_bound) is None
    assert friction.passivity_warning(friction.FrictionParams(sigma1=0.8001)) is not None
    assert friction.passivity_warning(friction.FrictionParams(Fs=1.0)) is None
    batch = friction.FrictionParams(sigma1=np.array([0.1, 0.5, 2.0]))
    assert "member 2" in friction.passivity_warning(batch)


def test_cylinder_uses_the_same_lugre():
    p = lj.Params()
    rng = np.random.default_rng(0)
    v = np.concatenate([[0.0, 1e-9], rng.normal(0.0, 0.05, 50)])
    z = rng.uniform(-1.0, 1.0, v.shape) * p.Fs / p.sigma0
    lugre = friction.LuGre()
    assert np.array_equal(cylinder.bristle_rate(v, z, p), lugre.rate(v, z, p))
    assert np.array_equal(cylinder.friction_force(v, z, p), lugre.force(v, z, p))
    assert np.array_equal(cylinder.stribeck(v, p), friction.stribeck(v, p))
    assert np.array_equal(cylinder.abs_reg(v, p.v_reg), friction.abs_reg(v, p.v_reg))
    # And inside the cylinder's vector field: dz and dv use LuGre's rate and force.
    x, p2 = np.full(v.shape, 0.05), np.full(v.shape, 2e5)
    _, dv, dz, _ = cylinder.rates((x, v, z, p2), p)
    assert np.array_equal(dz, lugre.rate(v, z, p))
    dv_expected = p.g - (lugre.force(v, z, p) + p2 * p.A2) / (p.m0 + p.m)
    assert np.allclose(dv, dv_expected, rtol=1e-14, atol=1e-12)


def test_friction_params_validation():
    with pytest.raises(ValueError, match="sigma0 must be positive, got -1"):
        friction.FrictionParams(sigma0=-1.0)
    with pytest.raises(ValueError, match="Fc must not exceed Fs"):
        friction.FrictionParams(Fc=2.0)
    with pytest.raises(ValueError, match="v_reg must be finite"):
        friction.FrictionParams(v_reg=float("nan"))
    # Inside jit (traced values) construction is not checked, and works.
    out = jax.jit(lambda s: friction.LuGre().force(0.1, 0.0, friction.FrictionParams(sigma0=s)))
    assert np.isfinite(out(2e5))
