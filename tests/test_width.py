"""The peak width: the pipeline's width against scipy.signal.peak_widths, the width term of
the belief against a numpy reference on the joint (depth x site) grid with the line's
residual integrated as a multivariate normal (scipy), the fitted term's document and grid,
and the NumPyro fit against data drawn with known parameters."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats
from scipy.signal import peak_widths

from jaxpalp import MixtureTable
from jaxpalp import site as S
from jaxpalp.controller import Action, Controller
from jaxpalp.grid import Grid
from jaxpalp.signal import peak_width
from jaxpalp.width import WidthEffect
from models.width import WidthFit, width_fit_from_dict, width_fit_of, width_fit_to_dict

DEPTHS = (2.0, 4.0, 6.0, 8.0)


def test_peak_width_matches_scipy_on_random_peaks():
    """150 random noisy peaks of random widths and windows (one compiled, vmapped call)."""
    import jax

    rng = np.random.default_rng(0)
    n, m = 300, 150
    t = np.arange(n)
    amp, centre = rng.uniform(0.1, 2, m), rng.uniform(0, n, m)
    sd = rng.uniform(1, 100, m)
    x = (amp[:, None] * np.exp(-0.5 * ((t - centre[:, None]) / sd[:, None]) ** 2)
         + 0.05 * rng.standard_normal((m, n)) + rng.uniform(-0.2, 0.2, (m, 1)))
    lo, hi = rng.integers(0, n // 3, m), rng.integers(2 * n // 3, n, m)
    window = (t >= lo[:, None]) & (t <= hi[:, None])
    got = np.asarray(jax.vmap(peak_width)(jnp.asarray(x, jnp.float32), jnp.asarray(window)))
    checked = 0
    for i in range(m):
        k = lo[i] + int(np.argmax(x[i, lo[i]:hi[i] + 1]))
        if x[i, k] <= 0:
            continue
        ref = peak_widths(x[i], [k], rel_height=0.5, prominence_data=(
            np.array([x[i, k]]), np.array([lo[i]]), np.array([hi[i]])))
        assert got[i] == pytest.approx(float(ref[0][0]), rel=1e-4, abs=1e-3), i
        checked += 1
    assert checked > 100


def test_peak_width_edges():
    x = jnp.asarray([0.0, 1.0, 2.0, 2.0, 1.0, 0.0])
    assert float(peak_width(x, jnp.ones(6, bool))) == pytest.approx(3.0)  # samples 1 .. 4
    # over half height at the window's start: the start bounds it (samples 2 .. 4)
    assert float(peak_width(x, jnp.asarray([0, 0, 1, 1, 1, 1], bool))) == pytest.approx(2.0)
    assert float(peak_width(x, jnp.zeros(6, bool))) == 0.0


# -- the belief ------------------------------------------------------------------------

N_DEPTH = 4


def _controller(rng, width=True, line_sd=0.012):
    grid = Grid(np.asarray(DEPTHS), np.asarray([0.68, 0.8]), k_detect=0.68)
    mu = np.log(np.asarray([0.6, 0.5, 0.45, 0.42, 0.05]))
    means = np.broadcast_to(np.exp(mu), (2, N_DEPTH + 1))[..., None].copy()
    table = MixtureTable(np.ones_like(means), means, 0.15 * means, family="truncnormal")
    sigma = rng.uniform(0.05, 0.1, N_DEPTH + 1)
    omega = rng.uniform(0.02, 0.04, (2, N_DEPTH + 1))
    site = S.site_effect(table, sigma, omega, n_site=41)
    loc = np.concatenate([np.broadcast_to(np.log([13.0, 14.5, 15.5, 16.0]), (2, 4)),
                          np.zeros((2, 1))], 1)
    wid = WidthEffect(jnp.asarray(loc, jnp.float32),
                      jnp.asarray(np.broadcast_to(0.3 * sigma, (2, 5)), jnp.float32),
                      jnp.asarray([0.004, 0.006], jnp.float32),
                      jnp.asarray(line_sd, jnp.float32))
    ctrl = Controller(grid, table, table, site=site, width=wid if width else None)
    return ctrl, site, wid


@pytest.mark.parametrize("per_cell", [False, True])
def test_width_belief_matches_the_joint_reference(per_cell):
    """Five longitudinal sweeps (F, W): P(d) against numpy on the (depth, z) grid, the
    widths' line residual integrated exactly as a multivariate normal (scipy); its sd one
    for every cell, or one per cell (a model's curve uncertainty)."""
    rng = np.random.default_rng(3)
    tau = np.random.default_rng(30).uniform(0.008, 0.03, N_DEPTH + 1) if per_cell else 0.012
    ctrl, site, wid = _controller(rng, line_sd=tau)
    obs = [(0, 0.48, 15.2), (1, 0.50, 15.3), (0, 0.47, 15.1), (1, 0.49, 15.25), (0, 0.5, 15.2)]
    st = ctrl.init()
    for k, f, w in obs:
        st = ctrl.observe(st, Action(jnp.int32(1), jnp.int32(k)), f, width=w)
    got = np.asarray(ctrl.result(st).p_depth, np.float64)

    z = np.asarray(site.nodes, np.float64)
    lw = np.asarray(site.log_prior, np.float64)
    sig = np.asarray(site.sigma, np.float64)
    mu = np.asarray(site.within.means, np.float64)[..., 0]
    om = np.asarray(site.within.scales, np.float64)[..., 0]
    loc, slope = np.asarray(wid.loc, np.float64), np.asarray(wid.slope, np.float64)
    w_sd = np.asarray(wid.within_sd, np.float64)
    ks = np.asarray([k for k, _, _ in obs])
    post = np.zeros(N_DEPTH)
    for d in range(N_DEPTH):
        cov = np.broadcast_to(tau, (N_DEPTH + 1,))[d] ** 2 + np.diag(w_sd[ks] ** 2)
        terms = np.zeros(z.size)
        for j, zj in enumerate(z):
            s = sig[d] * zj
            lf = sum(stats.lognorm(om[k, d], scale=np.exp(mu[k, d] + s)).logpdf(f)
                     for k, f, _ in obs)
            r = np.asarray([np.log(w) - loc[k, d] - slope[k, d] * zj for k, _, w in obs])
            lwid = stats.multivariate_normal(np.zeros(len(obs)), cov).logpdf(r) - np.sum(
                np.log([w for _, _, w in obs]))
            terms[j] = lw[j] + lf + lwid
        post[d] = np.logaddexp.reduce(terms)
    post = np.exp(post - np.logaddexp.reduce(post))
    np.testing.assert_allclose(got, post, rtol=2e-3, atol=1e-5)
    # and the width moved the belief: without it P(d) differs
    ctrl0, _, _ = _controller(np.random.default_rng(3), width=False, line_sd=tau)
    st0 = ctrl0.init()
    for k, f, _ in obs:
        st0 = ctrl0.observe(st0, Action(jnp.int32(1), jnp.int32(k)), f)
    assert np.max(np.abs(np.asarray(ctrl0.result(st0).p_depth) - got)) > 0.05


def test_nan_width_and_lateral_sweeps_leave_the_width_out():
    rng = np.random.default_rng(4)
    ctrl, _, _ = _controller(rng)
    ctrl0, _, _ = _controller(np.random.default_rng(4), width=False)
    lat, lon = Action(jnp.int32(0), jnp.int32(0)), Action(jnp.int32(1), jnp.int32(1))
    a, b = ctrl.init(), ctrl0.init()
    a = ctrl.observe(a, lat, 0.5, width=14.0)  # a lateral sweep's width is not used
    b = ctrl0.observe(b, lat, 0.5)
    for w in (None, float("nan"), -1.0):
        a = ctrl.observe(a, lon, 0.5, width=w)
        b = ctrl0.observe(b, lon, 0.5)
    np.testing.assert_allclose(np.asarray(a.belief.log_p_depth), np.asarray(b.belief.log_p_depth),
                               atol=1e-5)
    np.testing.assert_allclose(float(a.belief.logit_nodule), float(b.belief.logit_nodule),
                               atol=1e-4)
    np.testing.assert_allclose(np.asarray(a.belief.width_precision),
                               np.full(N_DEPTH + 1, 1 / 0.012**2), rtol=1e-5)


def test_a_width_alone_does_not_move_p_nodule_by_itself():
    """With an uninformative prominence model the width's no-nodule likelihood is its
    predictive under a nodule: P(N) stays where the prominence puts it."""
    rng = np.random.default_rng(5)
    ctrl, _, _ = _controller(rng)
    ctrl0, _, _ = _controller(np.random.default_rng(5), width=False)
    lon = Action(jnp.int32(1), jnp.int32(0))
    a = ctrl.observe(ctrl.init(), lon, 0.5, width=14.0)
    b = ctrl0.observe(ctrl0.init(), lon, 0.5)
    # one sweep from a flat belief: p(F, W | N) / p(F | none) pred(W) differs from
    # p(F | N) / p(F | none) only through the (depth, z) correlation of F and W
    assert abs(float(a.belief.logit_nodule) - float(b.belief.logit_nodule)) < 1.0


def test_controller_refuses_a_width_without_its_site_or_of_the_wrong_shape():
    rng = np.random.default_rng(6)
    ctrl, site, wid = _controller(rng)
    with pytest.raises(ValueError, match="site effect"):
        Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, width=wid)
    with pytest.raises(ValueError, match="width.loc"):
        Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, site=site,
                   width=wid._replace(loc=wid.loc[:, :3]))
    for bad in (jnp.asarray(0.0), jnp.full((N_DEPTH,), 0.01), jnp.full((2, N_DEPTH + 1), 0.01)):
        with pytest.raises(ValueError, match="line_sd"):
            Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, site=site,
                       width=wid._replace(line_sd=bad))
    with pytest.raises(ValueError, match="WidthEffect"):
        Controller(ctrl.grid, ctrl.lateral, ctrl.longitudinal, site=site, width=(1, 2))


# -- the fitted term -------------------------------------------------------------------


def _fit(**kw):
    args = dict(depths_mm=np.asarray(DEPTHS), stiffnesses=np.asarray([0.65, 0.8, 0.94]),
                mean=np.log([[13.0, 12.9, 12.8], [14.9, 14.7, 14.6], [16.2, 16.0, 15.9],
                             [16.4, 16.3, 16.1]]), gamma=0.3, line_sd=0.012,
                within_sd=np.asarray([0.004, 0.003, 0.003]), meta={"design": "test"})
    args.update(kw)
    return WidthFit(**args)


def test_width_fit_document_round_trips_and_lies_on_the_grid():
    fit = _fit()
    back = width_fit_from_dict(width_fit_to_dict(fit))
    np.testing.assert_allclose(back.mean, fit.mean)
    assert back.meta == fit.meta
    np.testing.assert_array_equal(back.gamma, np.full(4, 0.3))  # a scalar: every condition
    np.testing.assert_array_equal(back.line_sd, np.full(4, 0.012))
    loc = fit.loc_on(np.asarray(DEPTHS), fit.stiffnesses)
    np.testing.assert_allclose(loc[:, :-1], fit.mean.T, atol=1e-12)  # through the fitted means
    grid = np.linspace(2, 8, 31)
    loc = fit.loc_on(grid, [0.65, 0.72])
    assert np.all(np.diff(loc[0, :-1]) >= 0)  # monotone between monotone means (pchip)
    np.testing.assert_allclose(loc[1, :-1], fit.loc_on(grid, [0.65])[0, :-1]
                               + (7 / 15) * (fit.loc_on(grid, [0.8])[0, :-1]
                                             - fit.loc_on(grid, [0.65])[0, :-1]), atol=1e-12)
    from models.site import SiteFit

    site = SiteFit(np.asarray([2.0, 8.0, np.nan]), np.asarray([0.65, 0.94]),
                   np.full(3, 0.08), np.full(3, 0.01), np.full((3, 2), 0.03))
    we = fit.width_effect(site, grid, [0.65, 0.8])
    np.testing.assert_allclose(np.asarray(we.slope)[:, :-1], 0.3 * 0.08, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(we.line_sd), 0.012, rtol=1e-6)  # no shift_var
    # a curve uncertainty per condition: tau^2 + its linear interpolation, per cell
    shift = np.asarray([4e-4, 1e-4, 2e-4, 9e-4])
    moved = _fit(shift_var=shift)
    back = width_fit_from_dict(width_fit_to_dict(moved))
    np.testing.assert_allclose(back.shift_var, shift)
    assert width_fit_to_dict(fit).get("shift_var") is None
    want = np.sqrt(0.012**2 + np.append(np.interp(grid, DEPTHS, shift), 0.0))
    np.testing.assert_allclose(back.line_sd_on(grid), want, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(moved.width_effect(site, grid, [0.65]).line_sd), want,
                               rtol=1e-6)
    # a site effect with a moved curve's variance: the width's share of the shared factor
    # grows with it (the anchored term's mean errs by gamma times the curve's error), and
    # the line residual keeps its full sd
    cv = np.asarray([0.03, 0.05, 0.0]) ** 2
    moving = dataclasses.replace(site, curve_var=cv)
    we = moved.width_effect(moving, grid, [0.65, 0.8])
    shared = np.exp(np.interp(grid, [2.0, 8.0], np.log(np.sqrt(0.08**2 + cv[:2]))))
    np.testing.assert_allclose(np.asarray(we.slope)[:, :-1], np.broadcast_to(0.3 * shared,
                               (2, grid.size)), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(we.line_sd), want, rtol=1e-6)
    with pytest.raises(ValueError, match="site: expected the belief's site effect"):
        moved.width_effect(np.full(32, 0.08), grid, [0.65])


def test_width_fit_per_condition_share_and_line_sd_on_the_grid():
    """gamma linear and tau log-linear in depth between the conditions (constant beyond),
    per cell of the grid against numpy; a v1 document's scalars hold for every condition."""
    from models.site import SiteFit

    g = np.asarray([0.7, 0.5, 0.45, 0.4])
    tau = np.asarray([0.006, 0.008, 0.009, 0.011])
    shift = np.asarray([4e-6, 1e-6, 2e-6, 9e-6])
    fit = _fit(gamma=g, line_sd=tau, shift_var=shift)
    back = width_fit_from_dict(width_fit_to_dict(fit))
    np.testing.assert_array_equal(back.gamma, g)
    np.testing.assert_array_equal(back.line_sd, tau)
    grid = np.random.default_rng(4).uniform(1.0, 9.0, 40)
    site = SiteFit(np.asarray([2.0, 8.0, np.nan]), np.asarray([0.65, 0.94]),
                   np.asarray([0.03, 0.06, 0.5]), np.full(3, 0.01), np.full((3, 2), 0.03))
    we = fit.width_effect(site, grid, [0.65, 0.8])
    gq = np.interp(grid, DEPTHS, g)
    sig = np.exp(np.interp(grid, [2.0, 8.0], np.log([0.03, 0.06])))
    np.testing.assert_allclose(np.asarray(we.slope)[:, :-1],
                               np.broadcast_to(gq * sig, (2, grid.size)), rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(we.slope)[:, -1], 0.0)  # no nodule: not used
    tq = np.exp(np.interp(grid, DEPTHS, np.log(tau)))
    np.testing.assert_allclose(np.asarray(we.line_sd)[:-1],
                               np.sqrt(tq**2 + np.interp(grid, DEPTHS, shift)), rtol=1e-6)
    # v1: one gamma and one tau for every condition
    doc = dict(width_fit_to_dict(_fit()), schema_version=1, gamma=0.3, line_sd=0.012)
    old = width_fit_from_dict(doc)
    np.testing.assert_array_equal(old.gamma, np.full(4, 0.3))
    np.testing.assert_allclose(old.line_sd_on(grid)[:-1], 0.012, rtol=1e-12)
    with pytest.raises(ValueError, match="schema_version: expected 2"):
        width_fit_from_dict(dict(doc, schema_version=3))
    with pytest.raises(ValueError, match="WidthFit.gamma: expected a scalar or shape"):
        width_fit_from_dict(dict(width_fit_to_dict(fit), gamma=[0.3, 0.2]))


def test_width_fit_bad_inputs_are_named():
    with pytest.raises(ValueError, match="WidthFit.mean"):
        _fit(mean=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="WidthFit.line_sd"):
        _fit(line_sd=0.0)
    with pytest.raises(ValueError, match="WidthFit.line_sd"):
        _fit(line_sd=np.asarray([0.01, 0.01, -0.01, 0.01]))
    with pytest.raises(ValueError, match="WidthFit.gamma: expected finite"):
        _fit(gamma=np.asarray([0.3, np.nan, 0.3, 0.3]))
    for bad in (np.zeros(3), np.asarray([1e-4, -1e-4, 0.0, 0.0]), np.full(4, np.nan)):
        with pytest.raises(ValueError, match="WidthFit.shift_var"):
            _fit(shift_var=bad)
    with pytest.raises(ValueError, match="WidthFit.depths_mm"):
        _fit(depths_mm=np.asarray([2.0, 4.0, 4.0, 8.0]))
    doc = width_fit_to_dict(_fit())
    with pytest.raises(ValueError, match="missing field 'gamma'"):
        width_fit_from_dict({k: v for k, v in doc.items() if k != "gamma"})
    with pytest.raises(ValueError, match="schema"):
        width_fit_from_dict(dict(doc, schema="other"))

    class M:
        meta = {"fit_info": {"peak_width": {"schema": "jaxpalp.peak_width"}}}

    with pytest.raises(ValueError, match="m.fit_info.peak_width"):
        width_fit_of(M(), "m")


def test_fit_width_recovers_known_parameters():
    """Data drawn from the model (16 lines per condition, 3 stiffnesses, 4 repeats) with a
    share of the site factor and a line sd that change with depth."""
    from fitting.config import NUTSConfig
    from fitting.width import fit_width

    rng = np.random.default_rng(11)
    g_true = np.asarray([0.7, 0.5, 0.35, 0.2])
    tau_true = np.asarray([0.008, 0.011, 0.015, 0.02])
    true = _fit(gamma=g_true, line_sd=tau_true)
    n_s, n_k, n_r = 16, 3, 4
    depths = np.asarray([*DEPTHS, np.nan])
    sig_f = 0.12
    f = np.full((n_s, n_k, 5, n_r), np.nan)
    w = np.full_like(f, np.nan)
    for s in range(n_s):
        for c in range(5):
            zf = rng.standard_normal()
            u = tau_true[min(c, 3)] * rng.standard_normal()
            for k in range(n_k):
                f[s, k, c] = np.exp(-1.0 - 0.1 * c + sig_f * zf + 0.01 * rng.standard_normal(n_r))
                if c < 4:
                    w[s, k, c] = np.exp(true.mean[c, k] + g_true[c] * sig_f * zf + u
                                        + true.within_sd[k] * rng.standard_normal(n_r))
    # half the default sampler's draws: the recovery bounds are in posterior sds
    fit = fit_width(w, f, depths, true.stiffnesses, seed=0,
                    nuts=NUTSConfig(num_warmup=250, num_samples=250, num_chains=1))
    sd = np.asarray(fit.meta["gamma_posterior_sd"])
    assert np.all(np.abs(fit.gamma - g_true) < 3 * sd), (fit.gamma, sd)
    assert fit.gamma[0] - fit.gamma[3] > 2 * np.hypot(sd[0], sd[3])  # the fall is seen
    np.testing.assert_allclose(fit.line_sd, tau_true, rtol=0.5)
    assert fit.line_sd[3] > 1.5 * fit.line_sd[0]
    np.testing.assert_allclose(fit.within_sd, true.within_sd, rtol=0.3)
    np.testing.assert_allclose(fit.mean, true.mean, atol=0.02)
    assert fit.meta["design"] == {"n_lines": 64, "n_repeats": 4}
    # the curve's posterior uncertainty per condition: about a line's residual variance
    # over the condition's 16 lines
    assert fit.shift_var.shape == (4,)
    ratio = fit.shift_var / (tau_true**2 / n_s)
    assert np.all((ratio > 0.3) & (ratio < 3.0)), ratio
    assert fit.meta["mean_posterior_sd"] == pytest.approx(np.sqrt(fit.shift_var.mean()))
    assert np.all(fit.line_sd >= np.asarray(fit.meta["line_sd_posterior_mean"]))
    with pytest.raises(ValueError, match="expected at least 2 lines"):
        fit_width(np.full_like(w, np.nan), f, depths, true.stiffnesses)
    with pytest.raises(ValueError, match="width_mm, prominence, depths_mm"):
        fit_width(w[:, :, :4], f, depths, true.stiffnesses)


def test_cli_fit_stores_the_peak_width_and_palpate_uses_it(tmp_path, capsys, monkeypatch):
    """A sites:S,R campaign with peak widths: ``jaxpalp fit`` stores the term, and
    palpate's tables give the controller its WidthEffect with the model's site effect; a
    campaign without widths says so and gives none."""
    import jax

    import fitting.site as fs
    import fitting.width as fw
    from fitting.config import SITE_NUTS
    from fitting.data import synthetic_campaign
    from jaxpalp.cli import main
    from jaxpalp.cli.tables import controller_terms, load_tables
    from models.fitted import read_netcdf

    quick = SITE_NUTS.replace(num_warmup=40, num_samples=40)
    real_site, real_width = fs.fit_campaign_site_effect, fw.fit_campaign_width
    monkeypatch.setattr(fs, "fit_campaign_site_effect",
                        lambda ds, seed=0: real_site(ds, seed=seed, nuts=quick))
    monkeypatch.setattr(fw, "fit_campaign_width",
                        lambda ds, model=None, site=None, seed=0:
                        real_width(ds, model, site, seed=seed, nuts=quick))
    ds = synthetic_campaign(jax.random.PRNGKey(3), n_trials=8)
    t = np.arange(ds.sizes["trial"])
    ds = ds.assign_coords(site=(("direction", "trial"), np.stack([t, t // 4])),
                          repeat=(("direction", "trial"), np.stack([np.zeros_like(t), t % 4])))
    rng = np.random.default_rng(0)
    depth = ds["depth_mm"].values
    w = np.exp(np.log(12.0 + np.nan_to_num(depth, nan=20.0))[None, None, :, None]
               + 0.01 * rng.standard_normal(ds["prominence"].shape))
    ds["peak_width_mm"] = (ds["prominence"].dims, w)
    camp = tmp_path / "sites.nc"
    ds.to_netcdf(camp, engine="h5netcdf")
    out = tmp_path / "lab.nc"
    assert main(["fit", str(camp), "--out", str(out), "--steps", "100"]) == 0
    text = capsys.readouterr().out
    assert "peak width (longitudinal): 8 lines" in text
    assert "warning: 2 lines per condition" in text  # a small campaign is said to be one
    fit = width_fit_of(read_netcdf(out))
    assert fit is not None and "jaxpalp fit" in fit.meta["provenance"]
    tables = load_tables(model_path=str(out))
    terms = controller_terms("default", tables)
    site, width = terms["site"], terms["width"]
    assert site is not None and isinstance(width, WidthEffect)
    assert np.asarray(width.loc).shape == (tables.grid.n_stiffness, tables.grid.n_depth + 1)
    none = controller_terms("none", tables)
    assert (none["site"], none["width"]) == (None, None)
    ctrl = Controller(tables.grid, tables.tables["lateral"], tables.tables["longitudinal"],
                      site=site, width=width)
    st = ctrl.observe(ctrl.init(), Action(jnp.int32(1), jnp.int32(0)), 0.4, width=14.0)
    assert np.isfinite(np.asarray(st.belief.log_p_depth)).all()
    # without widths: the model has none, and fit says why
    camp2 = tmp_path / "sites2.nc"
    ds.drop_vars("peak_width_mm").to_netcdf(camp2, engine="h5netcdf")
    out2 = tmp_path / "lab2.nc"
    assert main(["fit", str(camp2), "--out", str(out2), "--steps", "100"]) == 0
    assert "no peak-width term fitted" in capsys.readouterr().out
    assert width_fit_of(read_netcdf(out2)) is None
    assert controller_terms("default", load_tables(model_path=str(out2)))["width"] is None


def test_transfer_width_recovers_a_tissue_shift_and_keeps_its_uncertainty_per_depth():
    """25 labelled longitudinal sweeps on 4 lines of a tissue whose mean log W is the
    source's + 0.06 - 0.03 (d - 5) / 3: the level and slope come back within their
    posterior sds, the rest is the source's, and the line sd grows by the shift's
    uncertainty."""
    from fitting.width import transfer_width
    from models.calibration import validate

    rng = np.random.default_rng(21)
    src = _fit()
    rows = []
    for line, d in enumerate(DEPTHS):
        u = 0.012 * rng.standard_normal()
        for _ in range(6 if line < 3 else 7):
            j = int(rng.integers(3))
            k = float(src.stiffnesses[j])
            m = src.mean[line, j] + 0.06 - 0.03 * (d - 5.0) / 3.0
            rows.append((k, d, float(np.exp(m + u + src.within_sd[j] * rng.standard_normal())),
                         line))
    k, d, w, site = (np.asarray(v) for v in zip(*rows, strict=True))
    cal = validate(["longitudinal"] * len(rows), k, d, np.full(len(rows), 0.3), min_trials=1,
                   site=site, width_mm=w)
    moved = transfer_width(src, cal, seed=0)
    a, a_sd = moved.meta["transfer"]["level"]
    b, b_sd = moved.meta["transfer"]["slope"]
    assert abs(a - 0.06) < 3 * a_sd and abs(b + 0.03) < 3 * b_sd
    assert moved.meta["transfer"]["rows"] == 25 and moved.meta["transfer"]["lines"] == 4
    assert np.all(moved.gamma == src.gamma) and np.all(moved.within_sd == src.within_sd)
    dz = (np.asarray(DEPTHS) - 5.0) / 3.0
    # the shift's uncertainty per condition, Var(a + b dz), on top of the source's tau:
    # at least the larger of the two parts' variances' share at each depth
    assert np.all(moved.line_sd == src.line_sd)
    assert np.all(moved.shift_var > 0) and moved.shift_var.shape == (4,)
    assert np.all(moved.shift_var <= (a_sd + np.abs(dz) * b_sd) ** 2 * (1 + 1e-9))
    assert np.all(moved.shift_var >= 0.5 * a_sd**2)
    np.testing.assert_allclose(moved.mean, src.mean + a + b * dz[:, None], atol=1e-9)
    # nothing to move with: no widths, or no longitudinal nodule row with one
    assert transfer_width(src, validate(["longitudinal"] * 3, [0.8] * 3, [4.0] * 3,
                                        [0.3] * 3, min_trials=1)) is None
    assert transfer_width(src, validate(["lateral"] * 3, [0.8] * 3, [4.0] * 3, [0.3] * 3,
                                        min_trials=1, width_mm=[14.0] * 3)) is None


def _lined_calibration(rng, src, log_f, log_w, gamma):
    """24 lines (6 per condition of DEPTHS) of 4 longitudinal sweeps at random levels of
    ``src``: log F = log_f[k, c] + zeta + 0.02 e and log W = log_w[c, k] + gamma zeta + u +
    omega_k e', the line's site factor zeta ~ N(0, 0.08^2) and width residual
    u ~ N(0, 0.012^2) shared by its sweeps."""
    from models.calibration import validate

    rows = []
    for line in range(24):
        c = line % 4
        zeta, u = 0.08 * rng.standard_normal(), 0.012 * rng.standard_normal()
        for _ in range(4):
            j = int(rng.integers(3))
            f = np.exp(log_f[j, c] + zeta + 0.02 * rng.standard_normal())
            w = np.exp(log_w[c, j] + gamma * zeta + u + src.within_sd[j] * rng.standard_normal())
            rows.append((float(src.stiffnesses[j]), DEPTHS[c], f, w, line))
    k, d, f, w, site = (np.asarray(v) for v in zip(*rows, strict=True))
    return validate(["longitudinal"] * len(rows), k, d, f, min_trials=1, site=site,
                    width_mm=w)


def test_transfer_width_anchored_on_the_moved_curve_follows_its_error_by_gamma():
    """Lines with site factors zeta of sd 0.08 on a tissue whose mean log W is the source's
    + 0.05, and a moved curve off the truth by e = +0.04 in log F: anchored, each line's dF
    = zeta - e is taken out, so the level comes back as 0.05 + gamma e (the mean log W at
    the moved curve's node 0) with a posterior sd near tau / sqrt(lines); without the
    anchor the level is 0.05 with the site factor's width share in its noise."""
    from fitting.width import transfer_width

    rng = np.random.default_rng(5)
    src = _fit()
    e, g = 0.04, float(src.gamma[0])
    mu_true = np.log(0.5) - 0.1 * np.asarray(DEPTHS)  # the tissue's log F curve (any)
    cal = _lined_calibration(rng, src, np.broadcast_to(mu_true, (3, 4)), src.mean + 0.05, g)

    def ref(dd, kk):  # the moved curve at node 0, a (stiffness, depth) table
        return np.broadcast_to(mu_true[np.searchsorted(DEPTHS, dd)] + e, (len(kk), len(dd)))

    def omega(dd, kk):
        return np.full((len(kk), len(dd)), 0.02)

    anchored = transfer_width(src, cal, lambda dd: np.full(np.shape(dd), 0.08),
                              log_f_ref=ref, f_within_sd=omega, seed=0)
    a, a_sd = anchored.meta["transfer"]["level"]
    assert anchored.meta["transfer"]["anchored_lines"] == 24
    assert abs(a - (0.05 + g * e)) < 3 * a_sd and a_sd < 2.5 * 0.012 / np.sqrt(24)
    free = transfer_width(src, cal, lambda dd: np.full(np.shape(dd), 0.08), seed=0)
    a0, a0_sd = free.meta["transfer"]["level"]
    assert free.meta["transfer"]["anchored_lines"] == 0
    assert abs(a0 - 0.05) < 3 * a0_sd and a0_sd > 1.5 * a_sd
    with pytest.raises(ValueError, match="log_f_ref, f_within_sd"):
        transfer_width(src, cal, log_f_ref=lambda dd, kk: np.zeros(3), seed=0)


def test_transfer_width_follows_the_moved_curve_by_gamma_at_every_level():
    """A tissue whose log F curve moves from the source's by a stiffness-dependent
    Dmu(K, d), and whose mean log W moves by gamma Dmu + 0.03; the moved curve errs by a
    stiffness-dependent e(K) as well. Following the moved curve, the moved mean log W errs
    by gamma e(K) at every level, the error the belief's site factor takes (so the error
    beyond it is the posterior's: within 3 sd of the level); with a and b alone it errs by
    gamma times e's mean over the sweeps' levels, and by gamma (Dmu - its mean) of the
    tissue's own change beside it, far outside that sd at the extreme levels."""
    from fitting.width import transfer_width

    rng = np.random.default_rng(8)
    src = _fit()
    ks, dd = np.asarray(src.stiffnesses), np.asarray(DEPTHS)
    g = float(src.gamma[0])  # one share for every condition
    kz = (ks - ks.mean()) / np.ptp(ks) * 2  # -1 ... 1 over the levels
    mu_src = np.log(0.5) - 0.1 * dd[None, :] + 0.2 * kz[:, None]  # (K, depth), any
    d_mu = 0.06 + 0.05 * kz[:, None] + 0.01 * (dd[None, :] - 5.0) / 3.0  # the tissue's move
    mu_true = mu_src + d_mu
    e = 0.03 * kz  # the moved curve's error per level
    m_true = src.mean + (g * d_mu).T + 0.03  # (condition, stiffness)
    cal = _lined_calibration(rng, src, mu_true, m_true, g)

    def table(t):  # a (stiffness, depth) table as the callables return it
        return lambda qd, qk: t[np.ix_(np.searchsorted(ks, qk), np.searchsorted(dd, qd))]

    def omega(qd, qk):
        return np.full((len(qk), len(qd)), 0.02)

    kw = dict(log_f_ref=table(mu_true + e[:, None]), f_within_sd=omega, seed=0)
    sig = lambda q: np.full(np.shape(q), 0.08)  # noqa: E731
    moved = transfer_width(src, cal, sig, source_log_f_ref=table(mu_src), **kw)
    info = moved.meta["transfer"]
    assert info["follows_curve"] and info["curve_follow_rms"] > 0.01
    beyond = moved.mean - m_true - g * e[None, :]  # (condition, stiffness)
    assert np.max(np.abs(beyond)) < 3 * info["level"][1] + 3 * info["slope"][1]
    alone = transfer_width(src, cal, sig, **kw)
    assert not alone.meta["transfer"]["follows_curve"]
    beyond0 = alone.mean - m_true - g * e[None, :]
    # the levels' spread of gamma (Dmu + e), 2 x 0.08 g from the softest to the stiffest
    assert np.all(np.abs(beyond0[:, [0, -1]]) > 5 * alone.meta["transfer"]["level"][1])
    with pytest.raises(ValueError, match="log_f_ref, source_log_f_ref"):
        transfer_width(src, cal, sig, source_log_f_ref=lambda qd, qk: np.zeros(2), **kw)


def test_calibration_rows_carry_their_width_through_select_concat_and_few_shot():
    import jax

    from fitting.data import from_campaign, synthetic_campaign
    from fitting.transfer import few_shot
    from models.calibration import concat, validate

    base = dict(min_trials=1)
    cal = validate(["longitudinal"] * 3, [0.8] * 3, [4.0] * 3, [0.3] * 3,
                   width_mm=[14.0, np.nan, 15.0], **base)
    np.testing.assert_array_equal(cal.select(np.asarray([True, False, True])).width_mm,
                                  [14.0, 15.0])
    plain = validate(["lateral"] * 2, [0.8] * 2, [4.0] * 2, [0.3] * 2, **base)
    pooled = concat([cal, plain])
    np.testing.assert_array_equal(pooled.width_mm[3:], [np.nan, np.nan])
    assert concat([plain, plain]).width_mm is None
    for bad in ([14.0, 0.0, 15.0], [14.0, np.inf, 15.0], [14.0, 15.0]):
        with pytest.raises(ValueError, match="width_mm: expected one width > 0 mm"):
            validate(["longitudinal"] * 3, [0.8] * 3, [4.0] * 3, [0.3] * 3, width_mm=bad, **base)
    # a campaign's peak_width_mm reaches the rows, and a few-shot draw keeps each row's own
    ds = synthetic_campaign(jax.random.PRNGKey(1), n_trials=4)
    w = np.random.default_rng(0).uniform(12, 17, ds["prominence"].shape)
    ds["peak_width_mm"] = (ds["prominence"].dims, w)
    rows = from_campaign(ds)
    lookup = {(str(a), float(k), float(d) if np.isfinite(d) else -1.0, float(f)): float(x)
              for a, k, d, f, x in zip(
                  np.broadcast_to(ds["direction"].values[:, None, None, None], w.shape).ravel(),
                  np.broadcast_to(ds["stiffness"].values[None, :, None, None], w.shape).ravel(),
                  np.broadcast_to(ds["depth_mm"].values[None, None, :, None], w.shape).ravel(),
                  ds["prominence"].transpose(*ds["prominence"].dims).values.ravel(), w.ravel(),
                  strict=True)}

    def key(c, i):
        d = c.depth_mm[i]
        return (str(c.direction[i]), float(c.stiffness_nm_per_rad[i]),
                float(d) if np.isfinite(d) else -1.0, float(c.prominence_n[i]))

    assert all(rows.width_mm[i] == lookup[key(rows, i)] for i in range(len(rows)))
    few = few_shot(ds, 12, jax.random.key(0))
    assert all(few.width_mm[i] == lookup[key(few, i)] for i in range(len(few)))
    assert from_campaign(ds.drop_vars("peak_width_mm")).width_mm is None


def test_campaigns_and_the_rig_observation_carry_the_peak_width():
    """The simulator's campaign keeps each sweep's width (the pipeline's) and its nodule's
    true x (what the position offset is fitted on); the rig's observation gives the width
    to the controller for a longitudinal sweep only."""
    import jax

    from hw.session_state import OBSERVATION_FIELDS, _logged_observation, observation
    from jaxpalp.sim import campaign
    from jaxpalp.sim.campaign import REGION_SPACING_MM
    from jaxpalp.sim.campaign_io import CONDITIONS

    ds = campaign(jax.random.key(0), n_trials=1, stiffnesses=(0.8,), conditions=("d4", "none"),
                  progress=False).dataset
    w = ds["peak_width_mm"].sel(condition="d4").values
    assert ds["peak_width_mm"].attrs["units"] == "mm"
    assert np.all(np.isfinite(w) & (w > 5) & (w < 40))
    x = ds["nodule_x_mm"]
    assert np.all(x.sel(condition="d4").values == REGION_SPACING_MM * (CONDITIONS.index("d4")
                                                                      - 2))
    assert np.all(np.isnan(x.sel(condition="none").values))

    class F:
        prominence, x_n, y_n, peak_width_mm = 0.4, 1.0, 2.0, 14.5

    assert observation(F(), "longitudinal")[3] == 14.5
    assert np.isnan(observation(F(), "lateral")[3])
    assert OBSERVATION_FIELDS[3] == "peak_width_mm"
    # a log written without widths replays with none
    assert np.isnan(_logged_observation({"observation": {"prominence_n": 0.4, "x_mm": 1.0,
                                                         "y_mm": None}})[3])


def test_line_df_is_measured_from_the_models_curve_when_given():
    """dF of a line: its sweeps' mean of log F minus the reference (numpy), the campaign's
    own condition means without one; a reference of the wrong shape is refused."""
    from fitting.width import line_arrays

    rng = np.random.default_rng(5)
    n_s, n_k, n_r = 4, 3, 2
    depths = np.asarray([4.0, np.nan, 2.0])  # unsorted, the no-nodule condition inside
    f = np.exp(rng.normal(-1.0, 0.1, (n_s, n_k, 3, n_r)))
    w = np.exp(rng.normal(2.5, 0.05, (n_s, n_k, 3, n_r)))
    f[1, 2, 0, 1] = np.nan  # a sweep without a peak
    ref = rng.normal(-1.0, 0.05, (n_k, 3))
    ref[:, 1] = np.nan
    _, _, cond, delta, d_sorted = line_arrays(w, f, depths, ref)
    np.testing.assert_array_equal(d_sorted, [2.0, 4.0])
    lf = np.log(f)
    for i, (s, c) in enumerate((s, c) for s in range(n_s) for c in (2, 0)):
        dev = lf[s, :, c, :] - ref[:, c][:, None]
        assert delta[i] == pytest.approx(np.nanmean(dev))
        assert cond[i] == (0 if c == 2 else 1)
    own = np.nanmean(lf, axis=(0, 3))  # the campaign's condition means
    _, _, _, d_own, _ = line_arrays(w, f, depths)
    _, _, _, d_ref, _ = line_arrays(w, f, depths, own)
    np.testing.assert_allclose(d_own, d_ref, atol=1e-12)
    with pytest.raises(ValueError, match="log_f_ref: expected finite values of shape"):
        line_arrays(w, f, depths, ref[:2])
    bad = ref.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="log_f_ref"):
        line_arrays(w, f, depths, bad)


def test_log_f_reference_is_the_beliefs_curve_at_site_node_zero():
    """log E[F] of the model's table minus (s^2 + omega^2) / 2 (numpy), at conditions and
    stiffnesses in any order; NaN where no nodule."""
    from fitting.width import log_f_reference
    from models import load_default
    from models.site import site_fit_of
    from models.table import predictive_table

    model = load_default()
    site = site_fit_of(model)
    depths = np.asarray([6.0, np.nan, 2.0, 4.0])
    ks = np.asarray([0.8, 0.68, 0.74])
    got = log_f_reference(model, site, depths, ks)
    assert got.shape == (3, 4) and np.all(np.isnan(got[:, 1]))
    grid = Grid(np.sort(depths[np.isfinite(depths)]), np.sort(ks), k_detect=0.68)
    mean = np.asarray(predictive_table(model, grid, "longitudinal", 32).mean(), float)
    s = np.asarray(site.shared_sigma_on(grid.depths), float)
    om = np.asarray(site.omega_on(grid.depths, grid.stiffnesses), float)
    want = np.log(mean) - 0.5 * (s[None, :] ** 2 + om**2)  # (K sorted, cell)
    for i, k in enumerate(ks):
        for j, d in enumerate(depths):
            if np.isfinite(d):
                ki = int(np.flatnonzero(grid.stiffnesses == k)[0])
                dj = int(np.flatnonzero(grid.depths == d)[0])
                assert got[i, j] == pytest.approx(want[ki, dj], abs=1e-5)
    with pytest.raises(ValueError, match="at least one nodule condition"):
        log_f_reference(model, site, np.asarray([np.nan]), ks)
