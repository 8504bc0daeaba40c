"""The site effect in every model a lab makes: calibration rows that know their sweep
line, the line-factor likelihood of a transfer (against numerical integration), the site
effect stored in a model file, fitted by ``fit`` from a campaign's repeats, carried by
``transfer``, and used by ``palpate`` by default (with a warning where a model has none).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import numpyro.distributions as dist
import pytest
import scipy.integrate
import scipy.stats as st

from fitting.config import TRANSFER_SVI, SVIConfig
from fitting.data import from_campaign, synthetic_campaign, write_csv
from models.calibration import concat, validate
from models.fitted import read_netcdf, write_netcdf
from models.site import (
    SiteFit,
    grouped_log_lik,
    row_sigma,
    site_fit_from_dict,
    site_fit_of,
    site_fit_to_dict,
    with_site_fit,
)


def _site_fit(sigma=(0.05, 0.08, 0.3)):
    return SiteFit(np.asarray([2.0, 6.0, np.nan]), np.asarray([0.65, 0.94]),
                   np.asarray(sigma, float), np.full(3, 0.01), np.full((3, 2), 0.03))


@pytest.fixture(scope="module")
def lined_ds():
    """A synthetic campaign whose longitudinal trials sit on 2 lines x 4 repeats and whose
    lateral trials each on their own line (the sites:S,R coordinates)."""
    ds = synthetic_campaign(jax.random.PRNGKey(3), n_trials=8)
    t = np.arange(ds.sizes["trial"])
    site = np.stack([t, t // 4])
    rep = np.stack([np.zeros_like(t), t % 4])
    return ds.assign_coords(site=(("direction", "trial"), site),
                            repeat=(("direction", "trial"), rep))


def test_calibration_rows_carry_their_line(lined_ds):
    cal = from_campaign(lined_ds)
    assert cal.site is not None and cal.site.shape == (len(cal),)
    g = cal.site_groups()
    # reference: one group per (direction, condition, line) for lines >= 0
    keys = {}
    want = [keys.setdefault((d, "none" if np.isnan(dd) else dd, s), len(keys))
            for d, dd, s in zip(cal.direction, cal.depth_mm, cal.site, strict=True)]
    np.testing.assert_array_equal(g, want)
    lon = cal.where_direction("longitudinal")
    n_lines = len(np.unique(lon.site_groups()))
    assert n_lines == 2 * len(np.unique(np.nan_to_num(lon.depth_mm, nan=-1)))
    sub = cal.select(cal.direction == "lateral")
    np.testing.assert_array_equal(sub.site, cal.site[cal.direction == "lateral"])
    # pooling keeps the inputs' lines apart; an input without lines gets -1 (its own)
    plain = validate(["lateral"] * 3, [0.7] * 3, [4.0] * 3, [0.5, 0.6, 0.7], min_trials=1)
    pooled = concat([cal, plain, cal])
    assert pooled.site[len(cal):len(cal) + 3].tolist() == [-1, -1, -1]
    assert set(pooled.site[:len(cal)]).isdisjoint(pooled.site[len(cal) + 3:])
    assert len(np.unique(pooled.site_groups())) == 2 * len(np.unique(g)) + 3
    assert validate(["lateral"], [0.7], [4.0], [0.5], min_trials=1).site_groups().tolist() == [0]


@pytest.mark.parametrize("bad", [[0.5, 1.0, 2.0], [-2, 0, 1], ["a", "b", "c"], [0, 1]])
def test_bad_site_ids_are_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match=r"site: expected one integer >= -1 per row"):
        validate(["lateral"] * 3, [0.7] * 3, [4.0] * 3, [0.5, 0.6, 0.7], min_trials=1,
                 site=bad)


def test_grouped_likelihood_is_the_integral_over_a_shared_factor():
    """Against scipy quadrature: each line's rows share F -> F e^{sigma z}, z ~ N(0, 1)."""
    rng = np.random.default_rng(11)
    n = 9
    loc, scale = rng.uniform(-1.5, -0.5, n), rng.uniform(0.1, 0.3, n)
    f = np.exp(loc + scale * rng.normal(size=n) + 0.1)
    group = np.asarray([0, 0, 0, 1, 1, 2, 3, 3, 4])  # group 2: one row; 4: padding
    sigma = np.asarray([0.1, 0.1, 0.1, 0.2, 0.2, 0.0, 0.15, 0.15, 0.1])
    weight = np.asarray([1.0] * 8 + [0.0])
    got = float(grouped_log_lik(dist.LogNormal(jnp.asarray(loc), jnp.asarray(scale)),
                                jnp.asarray(f), jnp.asarray(weight), jnp.asarray(group),
                                jnp.asarray(sigma), n_nodes=41))
    want = 0.0
    for g in range(4):
        m = (group == g) & (weight > 0)
        s = sigma[m][0]
        if s == 0:
            want += st.lognorm.logpdf(f[m], scale[m], scale=np.exp(loc[m])).sum()
            continue

        def integrand(z, m=m, s=s):
            fz = f[m] * np.exp(-s * z)
            return np.exp(np.sum(st.lognorm.logpdf(fz, scale[m], scale=np.exp(loc[m]))
                                 - s * z)) * st.norm.pdf(z)

        want += np.log(scipy.integrate.quad(integrand, -8, 8, limit=200)[0])
    assert got == pytest.approx(want, abs=2e-3)
    # no shared factor anywhere: the independent rows' sum
    indep = float(grouped_log_lik(dist.LogNormal(jnp.asarray(loc), jnp.asarray(scale)),
                                  jnp.asarray(f), jnp.asarray(weight), jnp.asarray(group),
                                  jnp.zeros(n)))
    ref = st.lognorm.logpdf(f[:8], scale[:8], scale=np.exp(loc[:8])).sum()
    assert indep == pytest.approx(ref, rel=1e-5)


def test_row_sigma_follows_the_fit_by_depth_and_direction():
    fit = _site_fit()
    s = row_sigma(fit, ["longitudinal", "longitudinal", "lateral", "longitudinal"],
                  [2.0, 4.0, 2.0, np.nan])
    want_4 = np.exp(0.5 * (np.log(0.05) + np.log(0.08)))  # log-linear half-way
    np.testing.assert_allclose(s, [0.05, want_4, 0.0, 0.3], rtol=1e-9)
    assert np.all(row_sigma(None, ["longitudinal"], [2.0]) == 0)


def test_curve_var_widens_the_shared_factor_round_trips_and_is_checked():
    import dataclasses

    from jaxpalp.grid import Grid
    from models import default_tables

    fit = dataclasses.replace(_site_fit(), curve_var=np.asarray([0.0025, 0.0036, 0.0]))
    back = site_fit_from_dict(site_fit_to_dict(fit))
    np.testing.assert_allclose(back.curve_var, fit.curve_var)
    assert "curve_var" not in site_fit_to_dict(_site_fit())  # an old document's shape
    g = Grid(np.asarray([2.0, 4.0, 6.0]), np.asarray([0.65, 0.94]), k_detect=0.65)
    shared = np.sqrt(np.asarray([0.05, 0.08, 0.3]) ** 2 + [0.0025, 0.0036, 0.0])
    np.testing.assert_allclose(fit.shared_sigma_on(g.depths)[[0, 2, 3]], shared, rtol=1e-9)
    table = default_tables(g)["longitudinal"]
    eff = fit.site_effect(table, g.depths, g.stiffnesses)
    # the same as a site fit whose line sd is the shared one
    plain = dataclasses.replace(fit, sigma=shared, curve_var=None).site_effect(
        table, g.depths, g.stiffnesses)
    for a, b in zip(jax.tree_util.tree_leaves(eff), jax.tree_util.tree_leaves(plain),
                    strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-6)
    with pytest.raises(ValueError, match="SiteFit.curve_var: expected 3 finite values"):
        dataclasses.replace(fit, curve_var=np.asarray([0.1, -0.1, 0.0]))


def test_site_effect_round_trips_in_a_model_file_and_refuses_a_bad_block(tmp_path):
    from models import load_default

    model = load_default()
    own = site_fit_of(model)  # the shipped model carries its site effect
    assert own is not None and own.direction == "longitudinal"
    fit = _site_fit()
    m = with_site_fit(model, fit, "a test")
    path = tmp_path / "m.nc"
    write_netcdf(m, path)
    back = site_fit_of(read_netcdf(path))
    np.testing.assert_allclose(back.sigma, fit.sigma)
    assert back.meta["provenance"] == "a test"
    assert site_fit_of(with_site_fit(m, None)) is None
    doc = site_fit_to_dict(fit)
    doc.pop("sigma")
    bad = dict(m.meta, fit_info=dict(m.meta["fit_info"], site_effect=doc))
    with pytest.raises(ValueError, match=r"model.fit_info.site_effect: missing field 'sigma'"):
        site_fit_of(type(m)(m.fits, m.method, m.grid, bad))


def test_campaign_site_arrays_and_the_fit_of_a_campaign(lined_ds):
    from fitting.config import SITE_NUTS
    from fitting.site import campaign_site_arrays, fit_campaign_site_effect

    prom, depths, ks = campaign_site_arrays(lined_ds)
    assert prom.shape == (2, lined_ds.sizes["stiffness"], lined_ds.sizes["condition"], 4)
    lon = lined_ds.sel(direction="longitudinal")["prominence"].transpose(
        "stiffness", "condition", "trial").values
    np.testing.assert_array_equal(prom[1, :, :, 2], lon[:, :, 6])  # trial 6: line 1, repeat 2
    np.testing.assert_array_equal(depths, lined_ds["depth_mm"].values)
    # no repeated lines: None (nothing to fit)
    one = lined_ds.assign_coords(site=(("direction", "trial"),
                                       np.zeros((2, lined_ds.sizes["trial"]), int)))
    assert campaign_site_arrays(one) is None
    assert campaign_site_arrays(lined_ds.drop_vars(["site", "repeat"])) is None
    fit = fit_campaign_site_effect(lined_ds,
                                   nuts=SITE_NUTS.replace(num_warmup=50, num_samples=50))
    assert fit.meta["design"] == {"n_sites": 2, "n_repeats": 4}
    assert len(fit.meta["anova_between_sd"]) == depths.size


@pytest.fixture(scope="module")
def source():
    from fitting.svi import fit_svi

    return fit_svi(from_campaign(synthetic_campaign(jax.random.PRNGKey(0), n_trials=8)),
                   svi=SVIConfig(max_steps=1000), seed=0, name="src")


def test_transfer_integrates_line_factors_and_carries_the_site_effect(source, lined_ds):
    """A source with a site effect: the transfer's sweeps of one line share a factor, so the
    new tissue's offset is less certain than from independent sweeps; the new model
    carries the source's site effect, and ``site=None`` is today's transfer."""
    from fitting.transfer import few_shot, transfer

    src = with_site_fit(source, _site_fit((0.2, 0.2, 0.4)), "test")
    ds = lined_ds.copy()
    ds = ds.assign_coords(site=(("direction", "trial"), np.zeros((2, ds.sizes["trial"]), int)))
    cal = few_shot(ds, 24, jax.random.PRNGKey(5))
    assert cal.site is not None
    svi = TRANSFER_SVI.replace(max_steps=750)
    lined = transfer(src, cal, seed=0, svi=svi)
    plain = transfer(src, cal, seed=0, svi=svi, site=None)
    info_l = lined.meta["fit_info"]["transfer"]["longitudinal"]
    info_p = plain.meta["fit_info"]["transfer"]["longitudinal"]
    assert info_l["site_lines"] >= 4 and info_p["site_lines"] == 0
    assert info_l["phi_sd"][0] > 1.2 * info_p["phi_sd"][0]  # the offset (first parameter)
    carried = site_fit_of(lined)
    np.testing.assert_allclose(carried.sigma, [0.2, 0.2, 0.4])
    assert "carried from the source model src" in carried.meta["provenance"]
    # the moved curve's posterior variance, shared by a session's sweeps: numpy over the
    # draws' own one-draw tables at the conditions (log of the mixture mean, averaged over
    # the levels), and in the belief's shared factor (sigma_on stays the line's)
    import dataclasses

    from jaxpalp.grid import Grid
    from models.fitted import FittedModel
    from models.table import predictive_table

    fit = lined.fit("longitudinal")
    th = fit.thinned(64)
    grid = Grid(np.asarray([2.0, 6.0]), np.asarray([0.65, 0.94]), k_detect=0.65)
    logs = []
    for i in range(next(iter(th.values())).shape[0]):
        one = dataclasses.replace(fit, draws={k: v[None, i:i + 1] for k, v in th.items()})
        t = predictive_table(FittedModel({"longitudinal": one}, "x", lined.grid, {}), grid,
                             "longitudinal", 1)
        w, mu, sc = (np.asarray(a, float) for a in (t.weights, t.means, t.scales))
        m = np.exp(mu + 0.5 * sc**2) if t.family == "lognormal" else mu
        logs.append(np.log(np.sum(w * m, axis=-1))[:, :2])
    want = np.var(np.stack(logs), axis=0).mean(axis=0)
    np.testing.assert_allclose(carried.curve_var[:2], want, rtol=1e-4, atol=1e-12)
    assert carried.curve_var[2] == 0.0 and np.all(carried.curve_var[:2] > 0)
    np.testing.assert_allclose(carried.shared_sigma_on(np.asarray([2.0, 6.0]))[:2],
                               np.sqrt(carried.sigma[:2] ** 2 + carried.curve_var[:2]),
                               rtol=1e-6)
    np.testing.assert_allclose(carried.sigma_on(np.asarray([2.0, 6.0])), [0.2, 0.2, 0.4])
    assert site_fit_of(plain) is None
    assert site_fit_of(transfer(source, cal, seed=0, svi=svi)) is None  # nothing to carry
    with pytest.raises(ValueError, match="site: expected 'source'"):
        transfer(src, cal, site="shipped")


def test_cli_transfer_takes_the_new_tissues_own_site_effect(tmp_path, source, lined_ds,
                                                          capsys):
    """``--site-effect FILE``: the transfer integrates and carries a site effect of the new
    tissue's own (a JSON file, or a model file that carries one) in place of the source's;
    ``none`` carries none; a model file without one is refused, naming it."""
    from fitting.transfer import few_shot
    from jaxpalp.cli import main
    from models.site import save_site_fit

    src = tmp_path / "src.nc"
    write_netcdf(with_site_fit(source, _site_fit((0.2, 0.2, 0.4)), "test"), src)
    ds = lined_ds.assign_coords(site=(("direction", "trial"),
                                      np.zeros((2, lined_ds.sizes["trial"]), int)))
    csv = tmp_path / "few.csv"
    write_csv(few_shot(ds, 24, jax.random.PRNGKey(5)), csv)
    own = tmp_path / "own.json"
    save_site_fit(_site_fit((0.04, 0.06, 0.3)), own)
    base = ["transfer", str(src), str(csv), "--max-steps", "300"]
    runs = {"source": None, str(own): own, "none": None}
    got = {}
    for choice in runs:
        out = tmp_path / f"{len(got)}.nc"
        assert main([*base, "--out", str(out), "--site-effect", choice]) == 0
        got[choice] = (site_fit_of(read_netcdf(out)), capsys.readouterr().out)
    np.testing.assert_allclose(got["source"][0].sigma, [0.2, 0.2, 0.4])
    assert f"carried from {src}" in got["source"][1]
    np.testing.assert_allclose(got[str(own)][0].sigma, [0.04, 0.06, 0.3])
    assert f"carried from {own}" in got[str(own)][1]
    assert got["none"][0] is None and "--site-effect none" in got["none"][1]
    # a model file as the source of the site effect: its own, or a clear refusal
    with_own = tmp_path / "lab.nc"
    write_netcdf(with_site_fit(source, _site_fit((0.04, 0.06, 0.3)), "lab fit"), with_own)
    out = tmp_path / "m.nc"
    assert main([*base, "--out", str(out), "--site-effect", str(with_own)]) == 0
    np.testing.assert_allclose(site_fit_of(read_netcdf(out)).sigma, [0.04, 0.06, 0.3])
    bare = tmp_path / "bare.nc"
    write_netcdf(source, bare)
    with pytest.raises(SystemExit, match="bare.nc: the model file has no site effect"):
        main([*base, "--out", str(out), "--site-effect", str(bare)])


def test_cli_fit_stores_the_site_effect_of_a_sites_campaign(tmp_path, lined_ds, capsys,
                                                           monkeypatch):
    import fitting.site as fs
    from fitting.config import SITE_NUTS
    from jaxpalp.cli import main
    from jaxpalp.cli.fit import NO_SITE_EFFECT

    real = fs.fit_campaign_site_effect
    monkeypatch.setattr(fs, "fit_campaign_site_effect", lambda ds, seed=0: real(
        ds, seed=seed, nuts=SITE_NUTS.replace(num_warmup=30, num_samples=30)))
    camp = tmp_path / "sites.nc"
    lined_ds.to_netcdf(camp, engine="h5netcdf")
    out = tmp_path / "lab.nc"
    assert main(["fit", str(camp), "--out", str(out), "--steps", "250"]) == 0
    text = capsys.readouterr().out
    assert "site effect (longitudinal): 2 lines x 4 repeats" in text
    from fitting.site import curve_variance

    lab = read_netcdf(out)
    stored = site_fit_of(lab)
    # the fitted curve's own uncertainty, as a transfer's: curve_variance of the model
    np.testing.assert_allclose(stored.curve_var, curve_variance(lab, stored), rtol=1e-6)
    assert np.all(stored.curve_var[np.isfinite(stored.depths_mm)] > 0)
    assert "the curve's own sd up to" in text
    csv = tmp_path / "cal.csv"
    write_csv(from_campaign(lined_ds), csv)
    out2 = tmp_path / "lab2.nc"
    assert main(["fit", str(csv), "--out", str(out2), "--steps", "250"]) == 0
    assert NO_SITE_EFFECT in capsys.readouterr().out
    assert site_fit_of(read_netcdf(out2)) is None
    # palpate's default: the model's own site effect, or none with a warning
    from jaxpalp.cli.tables import site_fit

    assert site_fit("default", False, model_path=str(out)) is not None
    assert site_fit("default", False, model_path=str(out2)) is None
    assert "has no site effect" in capsys.readouterr().err
    assert site_fit("none", False, model_path=str(out)) is None


def test_longitudinal_zero_auto_is_the_nodule_with_the_shipped_model_only():
    from jaxpalp.cli.tables import resolve_zero

    assert resolve_zero("auto", shipped_model=True) == "nodule"
    assert resolve_zero("auto", shipped_model=False) == "start"
    assert resolve_zero(None, shipped_model=True) == "nodule"
    assert resolve_zero("start", shipped_model=True) == "start"
