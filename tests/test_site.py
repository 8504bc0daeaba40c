"""The site effect of repeated sweeps: the within-site table, the joint (cell x site) Bayes
update and the controller with a site model, against float64 numpy / scipy references;
the NumPyro fit of the site model against data simulated with a known sigma."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from reference import mixture_logpdf, mixture_pdf, random_table, scipy_component
from scipy import stats

from jaxpalp import MixtureTable
from jaxpalp import belief as B
from jaxpalp import site as S


def _table(rng, family, n_depth=5):
    w, m, s = random_table(rng, n_stiffness=3, n_depth=n_depth, n_components=2, family=family)
    if family != "lognormal":
        m = m + 0.3  # prominences well away from 0, as measured
        s = np.minimum(s, 0.3 * m)
    return MixtureTable(w, m, s, family=family)


def _site(rng, family="truncnormal", n_site=41):
    marg = _table(rng, family)
    sigma = rng.uniform(0.03, 0.12, marg.n_depth + 1)
    omega = rng.uniform(0.01, 0.04, (marg.n_stiffness, marg.n_depth + 1))
    return marg, sigma, omega, S.site_effect(marg, sigma, omega, n_site=n_site)


@pytest.mark.parametrize("family", ["normal", "truncnormal", "lognormal"])
def test_site_model_mixed_over_sites_has_the_calibrated_mean(family):
    """F = e^{sigma z} G mixed over the nodes (numpy / scipy, on an F grid): its mean is the
    calibrated table's, its log-variance sigma^2 + omega^2."""
    rng = np.random.default_rng(1)
    marg, sigma, omega, site = _site(rng, family, n_site=81)
    w_nodes = np.exp(np.asarray(site.log_prior, np.float64))
    z = np.asarray(site.nodes, np.float64)
    wt, mu, sc = (np.asarray(a, np.float64) for a in (site.within.weights, site.within.means,
                                                      site.within.scales))
    f = np.linspace(1e-4, 5.0, 20001)
    for k in (0, marg.n_stiffness - 1):
        for c in range(marg.n_depth + 1):
            p = np.zeros_like(f)
            for zj, wj in zip(z, w_nodes, strict=True):
                s = sigma[c] * zj
                p += wj * np.exp(-s) * mixture_pdf("lognormal", f * np.exp(-s), wt[k, c],
                                                   mu[k, c], sc[k, c])
            norm = np.trapezoid(p, f)
            mean = np.trapezoid(f * p, f) / norm
            lm = np.trapezoid(np.log(f) * p, f) / norm
            lv = np.trapezoid((np.log(f) - lm) ** 2 * p, f) / norm
            assert mean == pytest.approx(float(marg.mean()[k, c]), rel=5e-3), (k, c)
            assert lv == pytest.approx(sigma[c] ** 2 + omega[k, c] ** 2, rel=0.03), (k, c)


def test_log_lik_matches_scipy_change_of_variables():
    rng = np.random.default_rng(2)
    marg, sigma, omega, site = _site(rng, n_site=9)
    mu = np.asarray(site.within.means, np.float64)[..., 0]
    z = np.asarray(site.nodes, np.float64)
    for f in rng.uniform(0.1, 1.5, 5):
        k = int(rng.integers(marg.n_stiffness))
        got = np.asarray(S.log_lik(site, f, k), np.float64)
        for c in range(marg.n_depth + 1):
            # log F ~ N(mu + sigma z, omega): scipy's lognorm at F
            want = stats.lognorm(omega[k, c], scale=np.exp(mu[k, c] + sigma[c] * z)).logpdf(f)
            np.testing.assert_allclose(got[c], want, rtol=2e-4, atol=2e-4)


@pytest.mark.parametrize("family", ["lognormal", "truncnormal", "normal"])
def test_log_lik_of_any_within_table_is_the_scaled_density(family):
    """log p(F | cell, z_j) = log p^w(F e^{-s}) - s, s = sigma z_j, for a within table of
    several components of any family (scipy mixture at the scaled F), and -inf at a
    prominence outside the support."""
    rng = np.random.default_rng(5)
    w, m, sc = random_table(rng, n_stiffness=3, n_depth=4, n_components=2, family=family)
    if family != "lognormal":
        m, sc = m + 0.3, np.minimum(sc, 0.3 * (m + 0.3))
    within = MixtureTable(w, m, sc, family=family)
    sigma = rng.uniform(0.03, 0.12, 5)
    nodes = np.linspace(-3.0, 3.0, 7)
    site = S.SiteEffect(within=within, sigma=jnp.asarray(sigma, jnp.float32),
                        nodes=jnp.asarray(nodes, jnp.float32),
                        log_prior=jnp.full(7, -np.log(7.0), jnp.float32))
    for f in rng.uniform(0.1, 1.5, 4):
        k = int(rng.integers(3))
        got = np.asarray(S.log_lik(site, f, k), np.float64)
        for c in range(5):
            s = sigma[c] * nodes
            want = mixture_logpdf(family, f * np.exp(-s), w[k, c], m[k, c], sc[k, c]) - s
            np.testing.assert_allclose(got[c], want, rtol=2e-4, atol=2e-4)
    if family != "normal":
        outside = np.asarray(S.log_lik(site, -0.1 if family == "truncnormal" else 0.0, 0))
        assert np.all(outside == -np.inf)


def _joint_reference(p_n, p_d, p_z, lik):
    """Bayes on the full joint {(d, z)} u {(none, z)}: (P(N|F), P(d|F), P(z|cell, F))."""
    joint = np.concatenate([p_n * p_d[:, None] * p_z[:-1], (1 - p_n) * p_z[-1:]], 0) * lik
    ev = joint.sum()
    p_n_post = joint[:-1].sum() / ev
    p_d_post = joint[:-1].sum(1) / joint[:-1].sum()
    p_z_post = joint / joint.sum(1, keepdims=True)
    return p_n_post, p_d_post, p_z_post


def test_update_site_matches_the_joint_bayes_reference():
    rng = np.random.default_rng(3)
    n_d, n_z = 7, 5
    upd = jax.jit(B.update_site)
    for _ in range(30):
        p_n = rng.uniform(0.05, 0.95)
        p_d = rng.dirichlet(np.ones(n_d))
        p_z = rng.dirichlet(np.ones(n_z), size=n_d + 1)
        lik = np.exp(rng.normal(0, 1.5, (n_d + 1, n_z)))
        b = B.Belief(jnp.asarray(np.log(p_n / (1 - p_n)), jnp.float32),
                     jnp.asarray(np.log(p_d), jnp.float32), jnp.asarray(np.log(p_z), jnp.float32))
        post, info = upd(b, jnp.asarray(np.log(lik), jnp.float32))
        want = _joint_reference(p_n, p_d, p_z, lik)
        assert float(B.p_nodule(post)) == pytest.approx(want[0], rel=1e-4, abs=1e-6)
        np.testing.assert_allclose(np.exp(post.log_p_depth), want[1], rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(np.exp(post.log_p_site), want[2], rtol=1e-4, atol=1e-6)
        assert bool(info.valid)


def test_update_site_rejects_nan_and_keeps_the_site_posterior():
    b = B.init(4, site_log_prior=np.log(np.full(3, 1 / 3)))
    bad = jnp.zeros((5, 3)).at[2, 1].set(jnp.nan)
    post, info = B.update_site(b, bad)
    assert not bool(info.valid)
    np.testing.assert_array_equal(np.asarray(post.log_p_site), np.asarray(b.log_p_site))
    # a likelihood constant over the nodes (a lateral sweep) leaves P(z | cell) as it was
    lik = jnp.asarray(np.random.default_rng(4).normal(0, 1, (5, 1))) + jnp.zeros((5, 3))
    post, info = B.update_site(b, lik)
    np.testing.assert_allclose(np.asarray(post.log_p_site), np.asarray(b.log_p_site), atol=1e-6)


PROFILE = [0.44, 0.4, 0.365, 0.335]


def _controller(site):
    from jaxpalp import Controller, Grid

    rng = np.random.default_rng(5)
    grid = Grid(np.linspace(2.0, 8.0, 4), np.asarray([0.65, 0.8, 0.94]), 0.65)
    w, m, s = random_table(rng, n_stiffness=3, n_depth=4, n_components=1)
    # a monotone depth profile: F falls 9 % per depth step, 8 % spread
    m = np.broadcast_to(np.asarray(PROFILE + [0.05])[None, :, None], m.shape)
    tab = MixtureTable(w, m, 0.08 * m, family="truncnormal")
    sg = None if site is None else S.site_effect(tab, np.full(5, site), np.full((3, 5), 0.03),
                                                 n_site=41)
    return Controller(grid, tab, tab, rule="fixed", site=sg, max_sweeps=30,
                      thresholds=(0.8, 1.0, 0.0))


def test_controller_with_a_site_model_does_not_count_one_site_error_many_times():
    """Twenty longitudinal sweeps reading the same 0.4 N: independent likelihoods put
    P(4 mm) at ~1; with a site sd of 7 % and 3 % within, the neighbours keep the
    probability the site's unknown offset leaves them (numpy reference on the joint)."""
    from jaxpalp.controller import Action

    act_lat, act_long = Action(jnp.int32(0), jnp.int32(0)), Action(jnp.int32(1), jnp.int32(0))
    out = {}
    for sig in (None, 0.07):
        ctrl = _controller(sig)
        st = ctrl.init()
        st = ctrl.observe(st, act_lat, 0.4)
        for _ in range(20):
            st = ctrl.observe(st, act_long, 0.4)
        out[sig] = np.asarray(ctrl.result(st).p_depth, np.float64)
    assert out[None][1] > 0.999
    # reference: per depth, the site-marginal likelihood of 20 equal readings + 1 lateral
    site = _controller(0.07).site
    z, lw = np.asarray(site.nodes, np.float64), np.exp(np.asarray(site.log_prior, np.float64))
    mu = np.asarray(site.within.means, np.float64)[0, :, 0]
    tab_m = np.asarray(PROFILE)
    lat = scipy_component("truncnormal", tab_m, 0.08 * tab_m).pdf(0.4)
    post = np.zeros(4)
    for d in range(4):
        s = 0.07 * z
        per = stats.lognorm(0.03, scale=np.exp(mu[d] + s)).pdf(0.4)
        post[d] = lat[d] * np.sum(lw * per**20)
    post /= post.sum()
    np.testing.assert_allclose(out[0.07], post, rtol=2e-3, atol=1e-5)
    assert out[0.07][1] < 0.9


def test_bad_inputs_are_named():
    from jaxpalp import Controller

    rng = np.random.default_rng(6)
    marg = _table(rng, "normal")
    om = np.full((marg.n_stiffness, marg.n_depth + 1), 0.02)
    with pytest.raises(ValueError, match="sigma"):
        S.within_table(marg, np.full(3, 0.05), om)
    with pytest.raises(ValueError, match="sigma"):
        S.within_table(marg, np.full(marg.n_depth + 1, -0.1), om)
    with pytest.raises(ValueError, match="omega"):
        S.within_table(marg, np.full(marg.n_depth + 1, 0.1), om[:1])
    with pytest.raises(ValueError, match="omega"):
        S.within_table(marg, np.full(marg.n_depth + 1, 0.1), 0 * om)
    with pytest.raises(ValueError, match="n_site"):
        S.site_nodes(4)
    with pytest.raises(ValueError, match="value_none"):
        S.on_grid([2.0, 3.0], [2.0], [0.05], np.nan)
    with pytest.raises(ValueError, match="at_depths_mm"):
        S.on_grid([2.0, 3.0], [4.0, 2.0], [0.05, 0.06], 0.3)
    ctrl = _controller(0.05)
    with pytest.raises(ValueError, match="site"):
        Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, site="not a site")
    small = S.site_effect(_table(rng, "normal", n_depth=2), np.full(3, 0.05),
                          np.full((3, 3), 0.02))
    with pytest.raises(ValueError, match="site.within"):
        Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, site=small)


def test_site_fit_recovers_a_known_sigma_and_round_trips(tmp_path):
    """NUTS on log prominences simulated from the model with known sigma, against the
    truth and the method-of-moments reference (one-way ANOVA)."""
    from fitting.config import SITE_NUTS
    from fitting.site import anova_site_sd, fit_site_effect
    from models.site import load_site_fit, save_site_fit

    rng = np.random.default_rng(7)
    n_s, n_k, n_r = 14, 3, 4
    depths = np.asarray([2.0, 5.0, np.nan])
    sigma = np.asarray([0.05, 0.09, 0.3])
    mean = np.log(np.asarray([[0.3, 0.35, 0.4], [0.2, 0.24, 0.28], [0.03, 0.035, 0.04]]))
    z = rng.normal(size=(n_s, 3))
    log_f = (mean.T[None, :, :, None] + (sigma * z)[:, None, :, None]
             + 0.02 * rng.normal(size=(n_s, n_k, 3, n_r)))
    f = np.exp(log_f)
    f[0, 0, 0, 0] = np.nan  # a sweep without a peak is left out, not fatal
    fit = fit_site_effect(f, depths, [0.65, 0.8, 0.94],
                          nuts=SITE_NUTS.replace(num_warmup=200, num_samples=200))
    between, within = anova_site_sd(f)
    np.testing.assert_allclose(fit.sigma, sigma, rtol=0.4)
    np.testing.assert_allclose(fit.sigma, between, rtol=0.25)
    np.testing.assert_allclose(fit.omega.mean(1), 0.02, rtol=0.25)
    assert fit.meta["sweeps_left_out"] == 1
    p = tmp_path / "site.json"
    save_site_fit(fit, p)
    back = load_site_fit(p)
    np.testing.assert_allclose(back.sigma, fit.sigma)
    assert np.isnan(back.depths_mm[-1])
    grid_sigma = back.sigma_on(np.linspace(2.0, 5.0, 4))
    assert grid_sigma.shape == (5,) and grid_sigma[-1] == pytest.approx(fit.sigma[-1])
    assert grid_sigma[0] == pytest.approx(fit.sigma[0]) and grid_sigma[3] == pytest.approx(
        fit.sigma[1])
    # 3 mm: log-linear between 2 and 5 mm
    want = np.exp(np.log(fit.sigma[0]) + (np.log(fit.sigma[1]) - np.log(fit.sigma[0])) / 3)
    assert grid_sigma[1] == pytest.approx(want, rel=1e-6)
    om = back.omega_on(np.linspace(2.0, 5.0, 4), [0.65, 0.7, 0.94])
    assert om.shape == (3, 5)
    np.testing.assert_allclose(om[2, [0, 3, 4]], fit.omega[[0, 1, 2], 2], rtol=1e-6)
    doc = json.loads(p.read_text())
    for bad, match in ((dict(doc, schema="x"), "schema"), ({k: v for k, v in doc.items()
                                                           if k != "sigma"}, "sigma")):
        p.write_text(json.dumps(bad))
        with pytest.raises(ValueError, match=match):
            load_site_fit(p)
    with pytest.raises(ValueError, match="prominence"):
        fit_site_effect(f[:, :, :, :1], depths, [0.65, 0.8, 0.94])


def test_shipped_site_effects_and_zero_references():
    """Each zero reference has its shipped model and site fit; the zero-over-the-nodule
    model shares the default's lateral fit; the site effect builds on the paper's grid."""
    import models
    from jaxpalp import Grid
    from jaxpalp.grid import ZERO_POINTS

    assert tuple(models.SHIPPED) == tuple(ZERO_POINTS)
    grid = Grid.paper()
    base = models.load_default()
    nod = models.load_default("nodule")
    for k, v in base.fits["lateral"].draws.items():
        np.testing.assert_array_equal(nod.fits["lateral"].draws[k], v)
    for zero in ZERO_POINTS:
        fit = models.load_default_site_fit(zero)
        assert np.all((fit.sigma[np.isfinite(fit.depths_mm)] > 0.01)
                      & (fit.sigma[np.isfinite(fit.depths_mm)] < 0.2))
        site = models.default_site_effect(grid, zero=zero)
        assert site.within.weights.shape[:2] == (grid.n_stiffness, grid.n_depth + 1)
        assert site.sigma.shape == (grid.n_depth + 1,)
    with pytest.raises(ValueError, match="zero"):
        models.load_default("middle")
