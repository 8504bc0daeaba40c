"""Few-shot transfer (issue 6): the tissue moves, the hierarchical density, the fit, the
evaluation helpers, the CLI and bad inputs.

References: numpy / scipy re-derivations on random inputs with fixed seeds; the
transfer's recovery of a known prominence scale on data drawn from the synthetic tables.
"""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats as st
from numpyro.infer.util import log_density

from fitting import transfer as T
from fitting.config import POPULATION_SVI, TRANSFER_NUTS, TRANSFER_SVI, SVIConfig
from fitting.data import from_campaign, synthetic_campaign, write_csv
from fitting.svi import fit_svi
from models.calibration import concat, validate
from models.fitted import FittedModel, read_netcdf, write_netcdf
from models.hierarchical import (
    N_TISSUE,
    TISSUE_PARAMS,
    PopulationPrior,
    apply_tissue,
    default_population,
    hierarchical_model,
)
from models.mixture import Design, MixtureSpec, design, mixture_params, n_params, unpack
from models.table import predictive_table

SCALE = 0.6  # the target tissue's prominences are the source's x 0.6


@pytest.fixture(scope="module")
def source_ds():
    return synthetic_campaign(jax.random.PRNGKey(0), n_trials=8)


@pytest.fixture(scope="module")
def source(source_ds):
    # log-normal components: the transfer tests include its F > 0 N refusal
    return fit_svi(from_campaign(source_ds), family="lognormal", svi=SVIConfig(max_steps=1000),
                   seed=0, name="src")


@pytest.fixture(scope="module")
def target_ds():
    ds = synthetic_campaign(jax.random.PRNGKey(1), n_trials=8)
    ds["prominence"] = ds["prominence"] * SCALE
    return ds


@pytest.fixture(scope="module")
def transferred(source, target_ds):
    train, _ = T.split_trials(target_ds)
    cal = T.few_shot(train, 50, jax.random.PRNGKey(5))
    return T.transfer(source, cal, seed=0, svi=TRANSFER_SVI.replace(max_steps=2000)), cal


def _spec(**kw):
    base = dict(family="lognormal", n_components=2, depth_degree=2, stiffness_degree=3,
                center=-1.0, spread=0.7, nn_center=-3.0, nn_spread=0.4)
    return MixtureSpec(**(base | kw))


def _row_params(params, x, spec):
    """mixture_params at the design's points (per point, or per cell gathered by x.cell)."""
    out = mixture_params(params, x, spec)
    cell = getattr(x, "cell", None)
    return tuple(np.asarray(a if cell is None else a[np.asarray(cell)], np.float64) for a in out)


def _points(rng, n=40):
    d = rng.uniform(2, 8, n)
    d[rng.random(n) < 0.3] = np.nan
    return d, rng.uniform(0.65, 0.94, n)


# -- the tissue moves --------------------------------------------------------------------


@pytest.mark.parametrize("which", range(N_TISSUE))
def test_each_tissue_parameter_moves_what_it_names(which):
    """One parameter at a time, against the closed form of its effect (numpy)."""
    rng = np.random.default_rng(which)
    spec = _spec()
    theta = unpack(jnp.asarray(rng.normal(0, 0.5, n_params(spec))), spec)
    d, k = _points(rng)
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    phi = np.zeros(N_TISSUE)
    phi[which] = 0.37
    lg0, loc0, s0 = _row_params(theta, x, spec)
    lg1, loc1, s1 = _row_params(apply_tissue(theta, phi, spec), x, spec)
    nod = np.isfinite(d)[:, None]
    v = (2 * (k - 0.65) / (0.94 - 0.65) - 1)[:, None]
    name = TISSUE_PARAMS[which]
    want_loc, want_scale = loc0.copy(), s0.copy()
    if name == "offset":
        want_loc = np.where(nod, loc0 + spec.spread * 0.37, loc0)
    elif name == "stiffness_slope":
        want_loc = np.where(nod, loc0 + spec.spread * 0.37 * v, loc0)
    elif name == "log_noise":
        want_scale = np.where(nod, s0 * np.exp(0.37), s0)
    elif name == "nn_offset":
        want_loc = np.where(nod, loc0, loc0 + spec.nn_spread * 0.37)
    elif name == "nn_stiffness_slope":
        want_loc = np.where(nod, loc0, loc0 + spec.nn_spread * 0.37 * v)
    elif name == "nn_log_noise":
        want_scale = np.where(nod, s0, s0 * np.exp(0.37))
    elif name == "log_gain":
        # the depth-dependent part of the main location, re-derived with numpy's Legendre
        u = 2 * (np.where(np.isfinite(d), d, 2.0) - 2) / 6 - 1
        pu = np.polynomial.legendre.legvander(u, 2)
        pv = np.polynomial.legendre.legvander(v[:, 0], 3)
        coef = np.asarray(theta["loc_coef"]).reshape(3, 4)
        depth_part = np.einsum("ni,nj,ij->n", pu[:, 1:], pv, coef[1:])
        want_loc = np.where(nod, loc0 + spec.spread * (np.exp(0.37) - 1) * depth_part[:, None],
                            loc0)
    np.testing.assert_allclose(loc1, want_loc, atol=2e-5)
    np.testing.assert_allclose(s1, want_scale, rtol=2e-5)
    np.testing.assert_allclose(lg1, lg0, atol=1e-6)  # weights never move


def test_zero_tissue_parameters_are_the_source():
    rng = np.random.default_rng(3)
    spec = _spec()
    theta = unpack(jnp.asarray(rng.normal(size=n_params(spec))), spec)
    moved = apply_tissue(theta, np.zeros(N_TISSUE), spec)
    for k in theta:
        np.testing.assert_array_equal(np.asarray(moved[k]), np.asarray(theta[k]))


@pytest.mark.parametrize("df", [None, 4.0])
def test_hierarchical_density_matches_scipy(df):
    """The model's log density at fixed latents = priors + a masked sum of scipy mixtures
    (the tissue latents normal, or Student-t for a heavy-tailed population)."""
    rng = np.random.default_rng(7)
    spec = _spec()
    n, n_t = 30, 2
    d, k = _points(rng, n)
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    tissue = rng.integers(0, n_t, n)
    weight = (rng.random(n) < 0.8).astype(float)
    f = rng.lognormal(-1.0, 0.5, n)
    p = n_params(spec)
    shape_loc, shape_scale = rng.normal(0, 0.3, p), rng.uniform(0.05, 0.2, p)
    pop = default_population()
    e, z = rng.normal(size=p), rng.normal(size=(n_t, N_TISSUE))
    kw = dict(spec=spec, n_tissues=n_t, shape_loc=jnp.asarray(shape_loc),
              shape_scale=jnp.asarray(shape_scale), pop_loc=jnp.asarray(pop.loc),
              pop_scale=jnp.asarray(pop.scale), pop_df=df)
    lp, _ = log_density(hierarchical_model, (x, jnp.asarray(tissue), jnp.asarray(weight),
                                             jnp.asarray(f)), kw,
                        {"shape_z": jnp.asarray(e), "z": jnp.asarray(z)})
    theta = shape_loc + shape_scale * e
    phi = np.asarray(pop.loc) + np.asarray(pop.scale) * z
    want = st.norm.logpdf(e).sum() + (st.norm.logpdf(z) if df is None else
                                      st.t.logpdf(z, df)).sum()
    for r in range(n):
        lg, loc, sc = (a[r] for a in _row_params(
            apply_tissue(unpack(jnp.asarray(theta), spec), phi[tissue[r]], spec), x, spec))
        w = np.exp(lg - lg.max())
        w /= w.sum()
        dens = np.sum(w * st.lognorm.pdf(f[r], s=sc, scale=np.exp(loc)))
        want += weight[r] * np.log(dens)
    np.testing.assert_allclose(float(lp), want, rtol=1e-4)


def test_population_prior_round_trip_and_bad_fields():
    pop = PopulationPrior(tuple(np.arange(N_TISSUE) * 0.1), (0.5,) * N_TISSUE, 3)
    assert PopulationPrior.from_dict(pop.to_dict()) == pop
    with pytest.raises(ValueError, match="population.scale"):
        PopulationPrior((0.0,) * N_TISSUE, (0.0,) * N_TISSUE)
    with pytest.raises(ValueError, match="population.loc"):
        PopulationPrior((0.0,) * 3, (1.0,) * N_TISSUE)
    bad = pop.to_dict() | {"names": ["a"]}
    with pytest.raises(ValueError, match="population.names"):
        PopulationPrior.from_dict(bad)
    heavy = PopulationPrior(pop.loc, pop.scale, 6, df=5)
    assert PopulationPrior.from_dict(heavy.to_dict()) == heavy and heavy.df == 5.0
    old = pop.to_dict()
    del old["df"]  # stored before the tails existed: a normal population
    assert PopulationPrior.from_dict(old).df is None
    for df in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="population.df"):
            PopulationPrior(pop.loc, pop.scale, 3, df=df)


def test_spec_without_stiffness_slope_is_refused():
    spec = _spec(stiffness_degree=0)
    theta = unpack(jnp.zeros(n_params(spec)), spec)
    with pytest.raises(ValueError, match="spec.stiffness_degree"):
        apply_tissue(theta, np.zeros(N_TISSUE), spec)


# -- the transfer ------------------------------------------------------------------------


def test_transfer_recovers_the_prominence_scale(source, transferred):
    """The target's F is the source's x 0.6: the offset must be log(0.6) / spread."""
    model, cal = transferred
    for d in ("lateral", "longitudinal"):
        spec = source.fits[d].spec
        info = model.meta["fit_info"]["transfer"][d]
        want = np.log(SCALE) / spec.spread
        # the offset and the stiffness/noise terms trade off a little on 25 sweeps
        assert abs(info["phi_mean"][0] - want) < 0.35 * abs(want), (d, info["phi_mean"], want)
        want_nn = np.log(SCALE) / spec.nn_spread
        # 5 no-nodule sweeps per direction: the offset trades with the stiffness slope
        assert abs(info["phi_mean"][4] - want_nn) < 0.6 * abs(want_nn), (d, info["phi_mean"])
    assert model.method == "transfer-svi"
    assert model.fits["lateral"].spec == source.fits["lateral"].spec


def test_transfer_beats_the_source_on_held_out_target_sweeps(source, transferred, target_ds):
    model, _ = transferred
    _, test = T.split_trials(target_ds)
    rows = from_campaign(test)
    for d in ("lateral", "longitudinal"):
        sub = rows.where_direction(d)
        args = (d, sub.prominence_n, sub.depth_mm, sub.stiffness_nm_per_rad)
        new = model.predictive_log_prob(*args, n_draws=50).mean()
        old = source.predictive_log_prob(*args, n_draws=50).mean()
        assert new > old + 0.2, (d, new, old)


def test_predictive_table_carries_the_posterior_spread(transferred):
    model, _ = transferred
    from jaxpalp.grid import Grid

    grid = Grid.paper()
    c = model.fits["longitudinal"].spec.n_components  # the mixture's, whatever its default
    tab = predictive_table(model, grid, "longitudinal", n_draws=8)
    assert tab.weights.shape == (grid.n_stiffness, grid.n_depth + 1, 8 * c)
    np.testing.assert_allclose(np.asarray(tab.weights).sum(-1), 1.0, atol=1e-5)
    loc = np.asarray(tab.means).reshape(grid.n_stiffness, grid.n_depth + 1, 8, c)[..., 0]
    assert np.all(loc.std(axis=-1) > 0)  # the draws differ: uncertainty is carried


def test_transferred_model_round_trips_with_its_population(tmp_path, transferred):
    model, _ = transferred
    path = tmp_path / "new.nc"
    write_netcdf(model, path)
    back = read_netcdf(path)
    assert back.method == model.method
    pop = T.population_of(back, "lateral")
    assert pop == default_population()
    np.testing.assert_allclose(back.fits["lateral"].draws["loc_coef"],
                               model.fits["lateral"].draws["loc_coef"])


@pytest.mark.parametrize("method", ["svi", "moments"])
def test_learn_population_puts_the_mean_between_the_tissues(source, source_ds, method):
    cals = []
    for s in (0.5, 1.5):
        ds = source_ds.copy()
        ds["prominence"] = source_ds["prominence"] * s
        cals.append(T.few_shot(ds, 40, jax.random.PRNGKey(int(10 * s))))
    pops = T.learn_population(source, cals, svi=POPULATION_SVI.replace(max_steps=1000),
                                method=method)
    for d, pop in pops.items():
        spread = source.fits[d].spec.spread
        lo, hi = np.log(0.5) / spread, np.log(1.5) / spread
        assert lo < pop.loc[0] < hi, (d, pop.loc, lo, hi)
        assert pop.n_tissues == 2
    stored = T.with_population(source, pops)
    assert T.population_of(stored, "lateral") == pops["lateral"]
    with pytest.raises(ValueError, match="at least 2 source tissues"):
        T.learn_population(source, cals[:1], method=method)
    assert all(p.df is None for p in pops.values())
    with pytest.raises(ValueError, match="df: expected None, a number"):
        T.learn_population(source, cals, method=method, df="t")
    if method == "moments":
        # the tails only: one chunk of steps is enough to see df set
        heavy = T.learn_population(source, cals, method=method, df="auto",
                                   svi=POPULATION_SVI.replace(max_steps=250))
        assert all(p.df == 1.0 for p in heavy.values())  # T - 1 = 1
        # two tissues x 0.5 and x 1.5: the spread of their offsets is the population's
        for d, pop in pops.items():
            spread = source.fits[d].spec.spread
            gap = (np.log(1.5) - np.log(0.5)) / spread
            assert 0.5 * gap < pop.scale[0] < 2.0 * gap, (d, pop.scale, gap)
        with pytest.raises(ValueError, match="method: expected one of"):
            T.learn_population(source, cals, method="em")


def test_nuts_agrees_with_svi_on_the_offset(source, transferred):
    _, cal = transferred
    sub = cal.select(cal.direction == "longitudinal")
    sub = dataclasses.replace(sub)  # a longitudinal-only calibration
    one = FittedModel({"longitudinal": source.fits["longitudinal"]}, source.method,
                      source.grid, source.meta)
    nuts = T.transfer(one, sub, method="nuts", seed=1,
                      nuts=TRANSFER_NUTS.replace(num_warmup=150, num_samples=150))
    svi = T.transfer(one, sub, method="svi", svi=TRANSFER_SVI.replace(max_steps=2000), seed=1)
    a = nuts.meta["fit_info"]["transfer"]["longitudinal"]
    b = svi.meta["fit_info"]["transfer"]["longitudinal"]
    assert a["divergences"] < 15
    assert abs(a["phi_mean"][0] - b["phi_mean"][0]) < 2 * max(a["phi_sd"][0], 0.05)
    assert nuts.fits["longitudinal"].draws["loc_coef"].shape[:2] == (1, 150)


# -- bad input ---------------------------------------------------------------------------


def _cal(n=10, direction=None, k=0.7, depth=4.0, f=0.5):
    dirs = direction or ["lateral", "longitudinal"] * (n // 2)
    return validate(np.asarray(dirs), np.full(n, k), np.full(n, depth), np.full(n, f),
                    min_trials=1)


def test_bad_inputs_name_the_field(source):
    with pytest.raises(ValueError, match="at least 5 labelled sweeps, got 4"):
        T.transfer(source, _cal(4))
    with pytest.raises(ValueError, match="at least 2 labelled longitudinal"):
        T.transfer(source, _cal(6, direction=["lateral"] * 5 + ["longitudinal"]))
    with pytest.raises(ValueError, match="depth_mm.*within the source's depth range"):
        T.transfer(source, _cal(depth=9.0))
    with pytest.raises(ValueError, match=r"\(lognormal\) needs F in its support \(positive\)"):
        T.transfer(source, _cal(f=0.0))
    with pytest.raises(ValueError, match="method: expected one of"):
        T.transfer(source, _cal(), method="mcmc")
    with pytest.raises(TypeError, match="source: expected a models.FittedModel"):
        T.transfer("src.nc", _cal())
    one = FittedModel({"longitudinal": source.fits["longitudinal"]}, "svi", source.grid, {})
    with pytest.raises(ValueError, match="direction: the source model has fits for"):
        T.transfer(one, _cal())
    # a source calibrated on 0.65..0.80 Nm/rad only: 0.94 is another stiffness range
    fits = {}
    for d, fit in source.fits.items():
        fits[d] = dataclasses.replace(fit, n_obs=fit.n_obs.sel(
            stiffness=fit.n_obs["stiffness"] <= 0.8))
    narrow = FittedModel(fits, "svi", source.grid, {})
    with pytest.raises(ValueError, match=r"stiffness_nm_per_rad.*\[0.65, 0.8\] Nm/rad, got 0.94"):
        T.transfer(narrow, _cal(k=0.94))


def test_few_shot_sampling_is_stratified(source_ds):
    cal = T.few_shot(source_ds, 10, jax.random.PRNGKey(0))
    assert len(cal) == 10
    for d in ("lateral", "longitudinal"):
        sub = cal.where_direction(d)
        assert len(sub) == 5
        # five sweeps of a direction: every condition once (d2..d8 and none)
        assert sorted(np.where(sub.nodule, sub.depth_mm, 0.0).tolist()) == [0, 2, 4, 6, 8]
    with pytest.raises(ValueError, match="n: expected >= 1"):
        T.few_shot(source_ds, 0, jax.random.PRNGKey(0))


def test_few_shot_lateral_sweeps_take_the_shifts_in_turn():
    # the lateral prominence depends on the shift: mark each trial's F with its shift
    ds = synthetic_campaign(jax.random.PRNGKey(4), n_trials=25)
    t = np.arange(25)
    ds = ds.assign(shift_mm=(("direction", "trial"), np.stack([5.0 * (t // 5), 0 * t])))
    p = ds["prominence"].transpose("direction", "stiffness", "condition", "trial").values.copy()
    p[0] = 1.0 + ds["shift_mm"].values[0] / 100.0
    ds["prominence"] = (("direction", "stiffness", "condition", "trial"), p)
    for draw in (lambda k: T.few_shot(ds, 26, k),
                 lambda k: T.few_shot_cells(ds, [("lateral", "d4", 0.8)] * 6, k)):
        cal = draw(jax.random.PRNGKey(1)).where_direction("lateral")
        got = np.round((cal.prominence_n - 1.0) * 100.0, 6)
        assert set(got) == {0.0, 5.0, 10.0, 15.0, 20.0}  # every shift, not only the first
        for d in np.unique(cal.depth_mm[cal.nodule]):
            at = got[cal.nodule & (cal.depth_mm == d)]
            assert len(set(at)) == min(len(at), 5)  # a condition's sweeps at distinct shifts


def test_split_trials_by_parity(source_ds):
    a, b = T.split_trials(source_ds)
    assert a["trial"].values.tolist() == [0, 2, 4, 6]
    assert b["trial"].values.tolist() == [1, 3, 5, 7]
    with pytest.raises(ValueError, match="campaign.trial"):
        T.split_trials(source_ds.isel(trial=[0]))


def test_closed_loop_scores_a_model(source, source_ds):
    _, test = T.split_trials(source_ds)
    r = T.closed_loop(source, test, jax.random.PRNGKey(0), n_episodes=20)
    for k in ("rmse_mm", "detection_rate", "false_positive_rate", "median_sweeps"):
        assert np.isfinite(r[k])
    assert 0 <= r["detection_rate"] <= 1 and r["rmse_mm"] < 3.0


# -- files and the CLI -------------------------------------------------------------------


def test_cli_transfer_end_to_end(tmp_path, source, target_ds, capsys):
    from jaxpalp.cli import main

    src = tmp_path / "src.nc"
    write_netcdf(source, src)
    cal = T.few_shot(target_ds, 12, jax.random.PRNGKey(2))
    csv = tmp_path / "new.csv"
    write_csv(cal, csv)
    assert T.load_new_calibration(csv).prominence_n.size == 12
    out = tmp_path / "new.nc"
    assert main(["transfer", str(src), str(csv), "--out", str(out), "--max-steps", "500"]) == 0
    model = read_netcdf(out)
    assert model.method == "transfer-svi"
    assert "offset" in capsys.readouterr().out
    # a mismatched schema: the source is not a model file, the CSV has the wrong columns
    assert main(["transfer", str(csv), str(csv), "--out", str(out)]) == 2
    assert "not a jaxpalp likelihood-model" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("direction,stiffness,depth_mm,prominence_n\nlateral,0.7,4,0.5\n")
    assert main(["transfer", str(src), str(bad), "--out", str(out)]) == 2
    assert "columns: expected exactly" in capsys.readouterr().err
    camp = tmp_path / "camp.nc"
    ds = target_ds.isel(trial=[0]).copy(deep=True)
    ds.attrs = dict(ds.attrs, schema="something.else")  # never touch the shared fixture
    ds.to_netcdf(camp, engine="h5netcdf")
    assert main(["transfer", str(src), str(camp), "--out", str(out)]) == 2
    assert "schema: expected 'jaxpalp.campaign'" in capsys.readouterr().err


def test_cli_transfer_keeps_the_source_zero_and_refuses_a_campaign_of_another(
        tmp_path, source, target_ds, capsys):
    """A transferred model sweeps as its source was calibrated (its fit_info's
    longitudinal_zero, which palpate reads); a campaign file whose longitudinal sweeps found
    their zero elsewhere is refused by name, before any fit."""
    import dataclasses

    from jaxpalp.cli import main
    from jaxpalp.cli.tables import model_zero

    meta = dict(source.meta, fit_info={**(source.meta.get("fit_info") or {}),
                                       "longitudinal_zero": "nodule"})
    src = tmp_path / "src_nodule.nc"
    write_netcdf(dataclasses.replace(source, meta=meta), src)
    few = target_ds.isel(trial=[0, 1]).copy(deep=True)
    camp, out = tmp_path / "few.nc", tmp_path / "new.nc"
    few.attrs = dict(few.attrs, longitudinal_zero="nodule")
    few.to_netcdf(camp, engine="h5netcdf")
    assert main(["transfer", str(src), str(camp), "--out", str(out), "--max-steps", "300"]) == 0
    assert model_zero(str(out)) == "nodule"
    capsys.readouterr()
    few.attrs = dict(few.attrs, longitudinal_zero="start")
    few.to_netcdf(camp, engine="h5netcdf")
    out.unlink()
    assert main(["transfer", str(src), str(camp), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "found their zero at 'start'" in err and "calibrated with 'nodule'" in err
    assert not out.exists()


def test_campaign_file_with_single_trials_is_accepted(tmp_path, target_ds):
    camp = tmp_path / "few.nc"
    target_ds.isel(trial=[0]).to_netcdf(camp, engine="h5netcdf")
    cal = T.load_new_calibration(camp)
    assert len(cal) == target_ds.sizes["direction"] * target_ds.sizes["stiffness"] * 5


# -- few-shot design, guides, the evaluation's ratio ------------------------------------


@pytest.mark.parametrize("n, share, want_lateral", [(5, 0.5, 3), (25, 0.5, 13), (25, 1 / 3, 9),
                                                     (6, 0.2, 2), (4, 0.9, 3)])
def test_few_shot_direction_share(source_ds, n, share, want_lateral):
    cal = T.few_shot(source_ds, n, jax.random.PRNGKey(3), lateral_share=share)
    lat = int(np.sum(cal.direction == "lateral"))
    assert lat == want_lateral and len(cal) == n
    if share == 0.5:  # the default alternates, lateral first
        assert list(cal.direction[:4]) == ["lateral", "longitudinal"] * 2


def test_few_shot_stratified_stiffness_spans_the_levels(source_ds):
    ks = np.sort(source_ds["stiffness"].values.astype(float))
    for seed in range(5):
        cal = T.few_shot(source_ds, 20, jax.random.PRNGKey(seed))
        for d in ("lateral", "longitudinal"):
            k = np.sort(cal.where_direction(d).stiffness_nm_per_rad)
            # 10 sweeps: the 10 evenly spaced levels (round(linspace)), ends included
            want = ks[np.round(np.linspace(0, ks.size - 1, k.size)).astype(int)]
            np.testing.assert_allclose(k, want)
    rnd = [T.few_shot(source_ds, 20, jax.random.PRNGKey(s), design="random")
           for s in range(5)]
    assert any(len(np.unique(c.stiffness_nm_per_rad)) < 20 for c in rnd)  # repeats happen


def test_few_shot_bad_design_and_share(source_ds):
    with pytest.raises(ValueError, match="design: expected one of"):
        T.few_shot(source_ds, 10, jax.random.PRNGKey(0), design="latin")
    with pytest.raises(ValueError, match="lateral_share: expected a fraction"):
        T.few_shot(source_ds, 10, jax.random.PRNGKey(0), lateral_share=1.0)


def test_mean_field_guide_transfer_and_bad_guide(source, target_ds, transferred):
    assert transferred[0].meta["fit_info"]["transfer"]["lateral"]["guide"] == "mvn"
    train, _ = T.split_trials(target_ds)
    cal = T.few_shot(train, 30, jax.random.PRNGKey(4))
    m = T.transfer(source, cal, svi=TRANSFER_SVI.replace(guide="normal", max_steps=1500), seed=0)
    info = m.meta["fit_info"]["transfer"]["longitudinal"]
    assert info["guide"] == "normal"
    want = np.log(SCALE) / source.fits["longitudinal"].spec.spread
    assert abs(info["phi_mean"][0] - want) < 0.35 * abs(want), info["phi_mean"]
    with pytest.raises(ValueError, match="guide: expected one of"):
        TRANSFER_SVI.replace(guide="laplace")


def _benchmark(name, monkeypatch):
    """The transfer evaluation's module ``name`` of benchmarks/ (scripts beside each other)."""
    import importlib
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    return importlib.import_module(name)


def test_ratio_interval_against_a_numpy_bootstrap():
    from fitting.bootstrap import ratio_interval

    rng = np.random.default_rng(11)
    draws = [rng.uniform(0.3, 0.6, 6).tolist(), rng.uniform(0.3, 0.6, 6).tolist()]
    refit = [0.4, 0.5]
    ratio, lo, hi = ratio_interval(draws, refit, n_boot=20_000, seed=1)
    assert ratio == pytest.approx(np.mean([np.mean(d) for d in draws]) / 0.45)
    # an independent bootstrap (other generator): the 90 % interval agrees to ~0.01
    r2 = np.random.default_rng(99)
    boot = [np.mean([r2.choice(d, len(d)).mean() for d in draws]) / 0.45
            for _ in range(20_000)]
    np.testing.assert_allclose([lo, hi], np.quantile(boot, [0.05, 0.95]), atol=0.01)
    assert lo < ratio < hi
    # identical draws: no spread, the interval collapses on the ratio
    flat = ratio_interval([[0.5] * 4, [0.5] * 4], refit)
    assert flat == pytest.approx((0.5 / 0.45,) * 3)


def test_eval_simulator_fingerprint_is_stable(monkeypatch):
    cache = _benchmark("transfer_cache", monkeypatch)
    a, b = cache.simulator_fingerprint(), cache.simulator_fingerprint()
    assert a == b and len(a) == 12


def test_eval_population_sources_are_never_a_target(monkeypatch):
    et = _benchmark("transfer_config", monkeypatch)
    runs = _benchmark("transfer_runs", monkeypatch)
    assert len(et.SOURCES) >= 3 and not set(et.SOURCES) & set(et.TARGETS)
    for name, (ph, proto, _) in et.SOURCES.items():
        for key, v in (ph | proto).items():
            taken = [(t[0] | t[1])[key] for t in et.TARGETS.values() if key in (t[0] | t[1])]
            assert taken, (name, key)  # a source moves along an axis some target varies
            assert all(abs(v - w) > 1e-6 for w in taken), (name, key, v, taken)
    for reduced in (False, True):
        assert set(et.SIZES[reduced]["sources"]) <= set(et.SOURCES)
    with pytest.raises(ValueError, match="population: expected one of"):
        runs.run(True, population="hand-set")
    with pytest.raises(ValueError, match="shape: expected one of"):
        runs.run(True, shape="target")
    with pytest.raises(ValueError, match="targets: expected names in"):
        runs.run(True, targets=("thin20",))


def test_pooled_library_keeps_every_row(source_ds, target_ds):
    a, b = from_campaign(source_ds), from_campaign(target_ds)
    pool = concat([a, b])
    assert len(pool) == len(a) + len(b)
    for f in ("prominence_n", "direction", "stiffness_nm_per_rad", "depth_mm"):
        np.testing.assert_array_equal(getattr(pool, f),
                                      np.concatenate([getattr(a, f), getattr(b, f)]))
    assert pool.synthetic and pool.tissue == f"pool of {a.tissue}, {b.tissue}"
    with pytest.raises(ValueError, match="expected at least one Calibration"):
        concat([])
    with pytest.raises(ValueError, match=r"calibrations\[1\]: expected a Calibration"):
        concat([a, source_ds])


# -- population files -------------------------------------------------------------------


def test_population_file_round_trip_and_bad_files(tmp_path):
    rng = np.random.default_rng(3)
    pops = {d: PopulationPrior(tuple(rng.normal(size=N_TISSUE)),
                               tuple(rng.uniform(0.1, 1.0, N_TISSUE)), 4)
            for d in ("lateral", "longitudinal")}
    path = tmp_path / "pop.json"
    T.save_population(pops, path)
    assert T.load_population(path) == pops
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="not JSON"):
        T.load_population(bad)
    bad.write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a JSON object"):
        T.load_population(bad)
    doc = json.loads(path.read_text())

    def write(**change):
        bad.write_text(json.dumps({**doc, **change}))
        return bad

    with pytest.raises(ValueError, match="schema: expected 'jaxpalp.population'"):
        T.load_population(write(schema="jaxpalp.sensor_tables"))
    with pytest.raises(ValueError, match="schema_version: expected 1, got 2"):
        T.load_population(write(schema_version=2))
    with pytest.raises(ValueError, match="populations: expected an object by direction"):
        T.load_population(write(populations=[]))
    with pytest.raises(ValueError, match="population: expected directions in"):
        T.load_population(write(populations={"diagonal": doc["populations"]["lateral"]}))
    d = pops["lateral"].to_dict()
    del d["scale"]
    with pytest.raises(ValueError, match="population: missing field 'scale'"):
        T.load_population(write(populations={"lateral": d}))
    with pytest.raises(FileNotFoundError):
        T.load_population(tmp_path / "none.json")
    with pytest.raises(TypeError, match=r"population\['lateral'\]: expected a PopulationPrior"):
        T.save_population({"lateral": pops["lateral"].to_dict()}, path)
    with pytest.raises(TypeError, match="population: expected a dict"):
        T.check_populations([pops["lateral"]])


def test_a_tight_population_pins_the_transfer_and_the_cli_reads_it(tmp_path, source,
                                                                  target_ds, capsys):
    """A population with a tiny scale fixes phi at its mean whatever the few sweeps say
    (the prior dominates), and ``jaxpalp transfer --population`` uses the file."""
    from jaxpalp.cli import main

    loc = np.linspace(-0.2, 0.2, N_TISSUE)
    tight = PopulationPrior(tuple(loc), (1e-3,) * N_TISSUE, 3)
    pops = {d: tight for d in ("lateral", "longitudinal")}
    cal = T.few_shot(target_ds, 12, jax.random.PRNGKey(6))
    m = T.transfer(source, cal, population=pops, svi=TRANSFER_SVI.replace(max_steps=500),
                   seed=0)
    for info in m.meta["fit_info"]["transfer"].values():
        np.testing.assert_allclose(info["phi_mean"], loc, atol=5e-3)
    assert T.population_of(m, "lateral") == tight
    with pytest.raises(ValueError, match="population: expected directions in"):
        T.transfer(source, cal, population={"up": tight})
    src, csv, pop, out = (tmp_path / n for n in ("src.nc", "new.csv", "pop.json", "new.nc"))
    write_netcdf(source, src)
    write_csv(cal, csv)
    T.save_population(pops, pop)
    assert main(["transfer", str(src), str(csv), "--out", str(out), "--max-steps", "500",
                 "--population", str(pop)]) == 0
    capsys.readouterr()
    back = read_netcdf(out)
    np.testing.assert_allclose(back.meta["fit_info"]["transfer"]["lateral"]["phi_mean"],
                               loc, atol=5e-3)
    pop.write_text("{}")
    assert main(["transfer", str(src), str(csv), "--out", str(out), "--population",
                 str(pop)]) == 2
    assert "schema: expected 'jaxpalp.population', got None" in capsys.readouterr().err


def test_heavy_tailed_population_lets_the_sweeps_move_a_far_tissue(source, target_ds):
    """The target's offset is ~15 population scales from the mean: a normal population
    pins it near the mean, a Student-t one (df 2) lets the sweeps move it most of the way."""
    train, _ = T.split_trials(target_ds)
    cal = T.few_shot(train, 30, jax.random.PRNGKey(8))
    scale = (0.05,) + default_population().scale[1:]
    got = {}
    for df in (None, 2.0):
        pop = PopulationPrior((0.0,) * N_TISSUE, scale, 6, df=df)
        m = T.transfer(source, cal, population={d: pop for d in source.fits}, seed=0,
                       svi=TRANSFER_SVI.replace(max_steps=1500))
        got[df] = m.meta["fit_info"]["transfer"]["longitudinal"]["phi_mean"][0]
    want = np.log(SCALE) / source.fits["longitudinal"].spec.spread
    assert abs(got[None]) < 0.4 * abs(want), (got, want)
    assert abs(got[2.0] - want) < 0.35 * abs(want), (got, want)
