"""jaxpalp.families against scipy.stats (norm, lognorm, truncnorm) on random parameters.

Tolerances: float64 (``jax.enable_x64``) log densities and log CDFs to 1e-9 relative,
moments to 1e-9; float32 (the default dtype) log densities to 2e-5 absolute + relative,
log CDFs to 1e-4, moments to 2e-4 relative on loc / scale >= -3 (below that the
truncated normal's variance 1 + alpha lam - lam^2 cancels in float32).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import scipy_component
from scipy import stats

from jaxpalp import MixtureTable, families
from models import MixtureSpec, spec_for_data
from models.mixture import Component

FAMILIES = ("normal", "lognormal", "truncnormal")


def _params(family, seed, n=300, min_ratio=-5.0):
    """Random (loc, scale) of one family: locations of log F around exp(-1.5) = 0.2 N for
    the log-normal, of F in N otherwise (down to loc / scale = min_ratio)."""
    rng = np.random.default_rng(seed)
    scale = rng.uniform(0.02, 0.8, n)
    if family == "lognormal":
        loc = rng.normal(-1.5, 1.0, n)
    else:
        loc = np.maximum(rng.uniform(-0.5, 1.5, n), min_ratio * scale)
    return loc, scale


def _points(family, loc, scale, seed):
    """One F per parameter, drawn from scipy's own quantiles (in the bulk and the tails)."""
    u = np.random.default_rng(seed).uniform(1e-3, 1 - 1e-3, loc.shape)
    return scipy_component(family, loc, scale).ppf(u)


@pytest.mark.parametrize("family", FAMILIES)
def test_log_prob_and_log_cdf_match_scipy_in_float64(family):
    fam = families.get(family)
    loc, scale = _params(family, 1)
    f = _points(family, loc, scale, 2)
    ref = scipy_component(family, loc, scale)
    with jax.enable_x64(True):
        lp = np.asarray(fam.log_prob(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale)))
        lc = np.asarray(fam.log_cdf(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale)))
        lm = np.asarray(fam.log_mass(jnp.asarray(loc), jnp.asarray(scale)))
        lp_pre = np.asarray(fam.log_prob(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale),
                                         jnp.asarray(lm)))
    assert lp.dtype == np.float64
    np.testing.assert_allclose(lp, ref.logpdf(f), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(lc, ref.logcdf(f), rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(lp_pre, lp)  # a precomputed log_mass changes nothing
    # log_mass: the log of the working normal's mass the support keeps
    kept = stats.norm.sf(0.0, loc, scale) if family == "truncnormal" else np.ones_like(loc)
    np.testing.assert_allclose(lm + np.zeros_like(loc), np.log(kept), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("family", FAMILIES)
def test_log_prob_and_log_cdf_match_scipy_in_float32(family):
    fam = families.get(family)
    loc, scale = _params(family, 3)
    f = _points(family, loc, scale, 4)
    ref = scipy_component(family, loc, scale)
    args = (jnp.asarray(f, jnp.float32), jnp.asarray(loc, jnp.float32),
            jnp.asarray(scale, jnp.float32))
    lp = np.asarray(jax.jit(fam.log_prob)(*args))
    assert lp.dtype == np.float32
    # the reference at the float32-rounded inputs: the test checks the formula, not rounding
    f32, loc32, scale32 = (np.asarray(a, np.float64) for a in args)
    ref = scipy_component(family, loc32, scale32)
    np.testing.assert_allclose(lp, ref.logpdf(f32), rtol=2e-5, atol=2e-5)
    lc = np.asarray(jax.jit(fam.log_cdf)(*args))
    np.testing.assert_allclose(lc, ref.logcdf(f32), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("family", FAMILIES)
def test_outside_the_support_is_minus_inf_without_nan(family):
    fam = families.get(family)
    f = np.array([-1.0, -1e-3, 0.0, 1e-3, 0.4])
    loc, scale = _params(family, 5, n=5)
    ref = scipy_component(family, loc, scale)
    with jax.enable_x64(True):
        inside = np.asarray(fam.in_support(jnp.asarray(f)))
        lp = np.asarray(fam.log_prob(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale)))
        lc = np.asarray(fam.log_cdf(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale)))
        grad = jax.grad(lambda m: jnp.sum(jnp.where(
            jnp.isfinite(lp), fam.log_prob(jnp.asarray(f), m, jnp.asarray(scale)), 0.0)))(
                jnp.asarray(loc))
    want_inside = ref.logpdf(f) > -np.inf
    np.testing.assert_array_equal(inside, want_inside)
    assert np.all(lp[~inside] == -np.inf) and np.all(np.isfinite(lp[inside]))
    np.testing.assert_allclose(lp[inside], ref.logpdf(f)[inside], rtol=1e-9)
    assert not np.any(np.isnan(lc)) and np.all(np.isfinite(np.asarray(grad)))
    assert fam.support in families.SUPPORTS


@pytest.mark.parametrize("family", FAMILIES)
def test_moments_match_scipy(family):
    fam = families.get(family)
    loc, scale = _params(family, 6, min_ratio=-5.0)
    mean, var = scipy_component(family, loc, scale).stats(moments="mv")
    with jax.enable_x64(True):
        m64, v64 = (np.asarray(a) for a in fam.moments(jnp.asarray(loc), jnp.asarray(scale)))
    np.testing.assert_allclose(m64, mean, rtol=1e-9)
    np.testing.assert_allclose(v64, var, rtol=1e-9)
    keep = loc / scale >= -3.0
    m32, v32 = (np.asarray(a) for a in jax.jit(fam.moments)(
        jnp.asarray(loc, jnp.float32), jnp.asarray(scale, jnp.float32)))
    np.testing.assert_allclose(m32[keep], mean[keep], rtol=2e-4)
    np.testing.assert_allclose(v32[keep], var[keep], rtol=2e-4)


@pytest.mark.parametrize("family", FAMILIES)
def test_samples_follow_the_scipy_distribution(family):
    """40,000 float32 draws per parameter pair: a Kolmogorov-Smirnov test against scipy's
    CDF (fixed key, so the p-value is a fixed number) and the mean within 5 standard
    errors."""
    fam = families.get(family)
    params = {"normal": [(0.3, 0.1), (-0.2, 0.5)], "lognormal": [(-1.5, 0.4), (0.0, 0.9)],
              "truncnormal": [(0.3, 0.1), (0.02, 0.2), (-0.3, 0.1)]}[family]
    n = 40000
    for i, (loc, scale) in enumerate(params):
        draws = np.asarray(fam.sample(jax.random.key(i), jnp.full(n, loc), jnp.full(n, scale)))
        assert draws.shape == (n,) and draws.dtype == np.float32
        ref = scipy_component(family, loc, scale)
        assert stats.kstest(draws, ref.cdf).pvalue > 1e-3, (loc, scale)
        assert abs(draws.mean() - ref.mean()) < 5 * ref.std() / np.sqrt(n)
        if fam.support != "real":
            assert draws.min() >= 0
    # broadcasting: loc (3, 1) against scale (4,)
    out = fam.sample(jax.random.key(9), jnp.full((3, 1), 0.2), jnp.full(4, 0.1))
    assert out.shape == (3, 4)


@pytest.mark.parametrize("family", FAMILIES)
def test_quadrature_points_lie_in_the_support_and_cover_each_component(family):
    fam = families.get(family)
    loc, scale = (a.reshape(2, 3) for a in _params(family, 7, n=6))
    z = np.linspace(-6.0, 6.0, 25)
    pts = np.asarray(fam.quadrature_points(jnp.asarray(loc), jnp.asarray(scale), z), np.float64)
    extra = 1 if family == "truncnormal" else 0
    assert pts.shape == (2, 3 * 25 + extra)
    assert np.all(np.diff(pts, axis=-1) >= 0)  # sorted
    assert np.all(np.asarray(fam.in_support(jnp.asarray(pts))))
    # every component's own points (mapped to F) are among them: the rule resolves it
    working = {"normal": lambda y: y, "lognormal": np.exp,
               "truncnormal": lambda y: np.maximum(y, 0.0)}[family]
    want = working(loc[..., None] + scale[..., None] * z).reshape(2, -1)
    for row in range(2):
        np.testing.assert_allclose(np.sort(want[row]), np.sort(pts[row])[extra:], rtol=1e-5)
    if family == "truncnormal":
        assert np.all(pts[:, 0] == 0.0)


@pytest.mark.parametrize("family", FAMILIES)
def test_working_variable_its_jacobian_and_the_density_agree(family):
    """log p(F) = log p_y(y(F)) + log |dy/dF|, with p_y the working normal cut to the
    support (scipy), and the log-Jacobian equal to log |dy/dF| by autodiff."""
    fam = families.get(family)
    loc, scale = _params(family, 8, n=50)
    f = _points(family, loc, scale, 9)
    with jax.enable_x64(True):
        y = np.asarray(fam.working(jnp.asarray(f)))
        jac = np.asarray(fam.log_jacobian(jnp.asarray(f)))
        dydf = np.asarray(jax.vmap(jax.grad(fam.working))(jnp.asarray(f)))
        lp = np.asarray(fam.log_prob(jnp.asarray(f), jnp.asarray(loc), jnp.asarray(scale)))
        lm = np.asarray(fam.log_mass(jnp.asarray(loc), jnp.asarray(scale)))
    np.testing.assert_allclose(y, np.log(f) if family == "lognormal" else f, rtol=1e-12)
    np.testing.assert_allclose(jac, np.log(np.abs(dydf)), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lp, stats.norm.logpdf(y, loc, scale) - lm + jac, rtol=1e-9)


def test_the_registry_and_its_error():
    assert families.FAMILIES == FAMILIES
    for name in FAMILIES:
        assert families.get(name).name == name and families.check(name) == name
    want = r"family: expected one of \('normal', 'lognormal', 'truncnormal'\), got 'cauchy'"
    with pytest.raises(ValueError, match=want):
        families.get("cauchy")
    with pytest.raises(ValueError, match="family: expected one of .* got 3"):
        families.get(3)
    with pytest.raises(ValueError, match=r"MixtureTable\.family: expected one of .*'gamma'"):
        MixtureTable(np.ones((1, 2, 1)), np.ones((1, 2, 1)), np.ones((1, 2, 1)), family="gamma")
    with pytest.raises(ValueError, match=r"^family: expected one of .*'gamma'"):
        MixtureSpec(family="gamma")
    with pytest.raises(ValueError, match=r"^family: expected one of .*'Normal'"):
        spec_for_data([0.2, 0.3], [2.0, np.nan], family="Normal")
    with pytest.raises(ValueError, match=r"^family: expected one of .*'beta'"):
        Component("beta", 0.0, 1.0)


def test_functions_broadcast_and_jit():
    rng = np.random.default_rng(10)
    loc, scale = jnp.asarray(rng.uniform(0.1, 1, (4, 3))), jnp.asarray(rng.uniform(0.1, 1, 3))
    f = jnp.asarray(rng.uniform(0.01, 1, (5, 1, 1)))
    for name in FAMILIES:
        fam = families.get(name)
        assert jax.jit(fam.log_prob)(f, loc, scale).shape == (5, 4, 3)
        assert jax.jit(fam.log_cdf)(f, loc, scale).shape == (5, 4, 3)
        assert all(a.shape == (4, 3) for a in jax.jit(fam.moments)(loc, scale))
