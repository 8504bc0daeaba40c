"""The smooth mixture likelihood (models.mixture) and its tables (models.table) against
numpy / scipy re-derivations of the parametrisation and the component densities."""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest
from reference import mixture_logpdf, scipy_component
from scipy.special import logsumexp, softmax

from jaxpalp import families
from jaxpalp.grid import Grid
from models import FittedModel, MixtureSpec, predictive_table, spec_for_data, to_table
from models.fitted import DirectionFit
from models.mixture import n_params, site_shapes, unpack

RNG = np.random.default_rng(20240611)


def _spec(family: str, c: int = 2, form: str = "shared", floor: float = 0.0) -> MixtureSpec:
    center = {"lognormal": -1.2, "truncnormal": 0.3, "normal": 0.3}[family]
    return MixtureSpec(family=family, n_components=c, center=center, spread=0.4,
                       nn_center=center - 0.5, nn_spread=0.2, component_form=form,
                       shape_depth_degree=1 if form == "shared" else 2,
                       scale_gap_floor=floor)


def _theta(spec: MixtureSpec, rng, shape=()) -> np.ndarray:
    return 0.4 * rng.standard_normal((*shape, n_params(spec)))


def _reference_params(p: dict, spec: MixtureSpec, d: float, k: float):
    """numpy re-derivation of the documented parametrisation at one (d, K)."""
    u = 2 * (d - spec.depth_range_mm[0]) / np.ptp(spec.depth_range_mm) - 1
    v = 2 * (k - spec.stiffness_range_nm_per_rad[0]) / np.ptp(spec.stiffness_range_nm_per_rad) - 1
    leg = np.polynomial.legendre.Legendre.basis
    pv = np.array([leg(j)(v) for j in range(spec.stiffness_degree + 1)])
    if np.isnan(d):
        pre, b, wb, c0, s0 = "nn_", pv, np.array([1, v]), spec.nn_center, spec.nn_spread
    else:
        pu = np.array([leg(i)(u) for i in range(spec.depth_degree + 1)])
        pw = [leg(i)(u) for i in range(spec.shape_depth_degree + 1)]
        pre, b, wb, c0, s0 = "", np.outer(pu, pv).ravel(), np.array([*pw, v]), spec.center, \
            spec.spread
    loc = [c0 + s0 * b @ p[pre + "loc_coef"]]
    logs = [np.log(s0) + b @ p[pre + "log_scale_coef"]]
    logits = [0.0]
    for c in range(spec.n_components - 1):
        if spec.component_form == "shared":
            loc.append(loc[0] + s0 * p[pre + "loc_shift"][c])
            gap = p[pre + "scale_gap_raw"][c]
        else:  # shifts in units of the main component's scale, everything on W
            loc.append(loc[0] + np.exp(logs[0]) * (wb @ p[pre + "loc_shift"][c]))
            gap = wb @ p[pre + "scale_gap_raw"][c]
        logs.append(logs[-1] + spec.scale_gap_floor + np.log1p(np.exp(gap)))
        logits.append(wb @ p[pre + "logit_coef"][c])
    return softmax(np.array(logits)), np.array(loc), np.exp(np.array(logs))


def _model(spec: MixtureSpec, theta: np.ndarray, grid: Grid | None = None) -> FittedModel:
    """A FittedModel with given draws (chain, draw, n_params), both directions alike."""
    draws = unpack(theta, spec)
    fits = {d: DirectionFit(spec, draws) for d in ("lateral", "longitudinal")}
    return FittedModel(fits, "test", grid or Grid.paper())


@pytest.mark.parametrize("form,floor", [("shared", 0.0), ("smooth", 0.0), ("smooth", 0.2)])
@pytest.mark.parametrize("family", ["lognormal", "truncnormal", "normal"])
def test_log_prob_matches_scipy_rederivation(family, form, floor):
    spec = _spec(family, c=3, form=form, floor=floor)
    theta = _theta(spec, RNG)
    model = _model(spec, theta[None, None])
    n = 40
    d = RNG.uniform(2, 8, n)
    d[::5] = np.nan  # no-nodule rows
    k = RNG.uniform(0.65, 0.94, n)
    f = RNG.uniform(0.01, 2.0, n)
    got = model.log_prob("lateral", f, d, k)
    p = unpack(theta, spec)
    want = [mixture_logpdf(family, f[i], *_reference_params(p, spec, d[i], k[i]))
            for i in range(n)]
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-4)  # float32 vs float64


@pytest.mark.parametrize("family", ["lognormal", "truncnormal", "normal"])
def test_to_table_agrees_with_the_model_on_any_grid(family):
    spec = _spec(family)
    theta = _theta(spec, RNG)
    model = _model(spec, theta[None, None])
    grid = Grid(depths=[2.0, 3.3, 5.1, 8.0], stiffnesses=[0.65, 0.7123, 0.94], k_detect=0.65)
    table = to_table(model, grid, "longitudinal")
    assert table.family == family
    assert table.weights.shape == (3, 5, 2)
    f = 0.37
    lp_table = np.asarray(table.log_prob(f))  # (n_k, n_cell)
    cells = np.append(grid.depths, np.nan)
    dd = np.tile(cells, grid.n_stiffness)
    kk = np.repeat(grid.stiffnesses, cells.size)
    lp_model = model.log_prob("longitudinal", np.full(dd.size, f), dd, kk)
    np.testing.assert_allclose(lp_table.ravel(), lp_model, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("family", ["lognormal", "truncnormal", "normal"])
def test_the_table_and_the_numpyro_distributions_are_one_density(family, monkeypatch):
    """The drift guard: the controller's MixtureTable and every NumPyro distribution of the
    fit (the mixture, the zero-binned one for F > 0, the hierarchical one at phi = 0) give
    the same log density for the same parameters, and all of them read it from
    ``jaxpalp.families``: moving the family's log_prob by 1 nat moves each by 1 nat."""
    from models.hierarchical import N_TISSUE, tissue_distribution
    from models.mixture import _jnp_design, calibration_distribution, mixture_distribution

    spec = _spec(family, c=3, form="smooth", floor=0.2)
    theta = _theta(spec, RNG)
    grid = Grid(depths=[2.0, 3.3, 5.1, 8.0], stiffnesses=[0.65, 0.7123, 0.94], k_detect=0.65)
    table = to_table(_model(spec, theta[None, None]), grid, "lateral")
    cells = np.append(grid.depths, np.nan)
    x = _jnp_design(np.tile(cells, grid.n_stiffness), np.repeat(grid.stiffnesses, cells.size),
                    spec)
    n = x.cell.shape[0]
    p = {k: jnp.asarray(v) for k, v in unpack(theta, spec).items()}
    fs = np.append(RNG.uniform(0.005, 2.5, 5), 4.0)  # in every family's support, one tail

    def densities():  # evaluated eagerly: every call reads the registry as it is now
        f_rows = jnp.broadcast_to(jnp.asarray(fs)[:, None], (fs.size, n))
        dists = (mixture_distribution(p, x, spec), calibration_distribution(p, x, spec),
                 tissue_distribution(jnp.asarray(theta), jnp.zeros((1, N_TISSUE)),
                                     jnp.zeros(n, int), x, spec))
        tab = np.asarray(table.log_prob(jnp.asarray(fs))).reshape(fs.size, n)
        return tab, [np.asarray(d.log_prob(f_rows)) for d in dists]

    tab, others = densities()
    assert np.all(np.isfinite(tab))
    for got in others:
        np.testing.assert_allclose(got, tab, rtol=1e-5, atol=1e-5)
    fam = families.get(family)
    monkeypatch.setitem(families._REGISTRY, family, fam._replace(
        log_prob=lambda f, loc, scale, log_mass=None: fam.log_prob(f, loc, scale, log_mass) + 1))
    tab1, others1 = densities()
    for before, after in zip([tab, *others], [tab1, *others1], strict=True):
        np.testing.assert_allclose(after - before, 1.0, atol=1e-4)


def test_predictive_table_is_the_mixture_over_draws():
    spec = _spec("lognormal")
    theta = _theta(spec, RNG, (2, 3))  # 2 chains x 3 draws
    model = _model(spec, theta)
    grid = Grid(depths=[2.0, 5.0, 8.0], stiffnesses=[0.68, 0.8], k_detect=0.68)
    table = predictive_table(model, grid, "lateral", n_draws=6)
    assert table.n_components == 6 * 2
    f = np.array([0.05, 0.3, 1.1])
    per_draw = []
    for c in range(2):
        for s in range(3):
            per_draw.append(np.asarray(to_table(_model(spec, theta[c, s][None, None]), grid,
                                                "lateral").log_prob(f)))
    want = logsumexp(np.stack(per_draw), axis=0) - np.log(6)
    np.testing.assert_allclose(np.asarray(table.log_prob(f)), want, rtol=1e-4, atol=1e-4)


def test_parameter_blocks_round_trip():
    spec = _spec("normal", c=3)
    theta = _theta(spec, RNG, (4,))
    blocks = unpack(theta, spec)
    assert {k: v.shape[1:] for k, v in blocks.items()} == site_shapes(spec)
    from models.mixture import pack

    np.testing.assert_array_equal(pack(blocks, spec), theta)


def test_bad_specs_and_grids_raise_naming_the_field():
    with pytest.raises(ValueError, match="family"):
        MixtureSpec(family="gamma")
    with pytest.raises(ValueError, match="n_components"):
        MixtureSpec(n_components=0)
    with pytest.raises(ValueError, match="prominence_n.*lognormal"):
        spec_for_data([0.0, 0.2, 0.3], [2.0, 4.0, np.nan], family="lognormal")
    model = _model(_spec("normal"), _theta(_spec("normal"), RNG)[None, None])
    with pytest.raises(ValueError, match="grid.depths"):
        to_table(model, Grid(depths=[1.0, 4.0], stiffnesses=[0.7], k_detect=0.7), "lateral")
    with pytest.raises(ValueError, match="direction"):
        to_table(model, Grid.paper(), "diagonal")
    with pytest.raises(ValueError, match="draws"):
        DirectionFit(_spec("normal"), {"loc_coef": np.zeros((1, 1, 12))})


@pytest.mark.parametrize("family", ["truncnormal", "normal", "lognormal"])
def test_fit_scores_zeros_by_the_zero_bin_and_other_rows_by_the_density(family):
    """ZeroBinned (what the fit scores): log P(F <= delta) / delta at F = 0 (scipy cdf), the
    mixture's density elsewhere."""
    import jax.numpy as jnp

    from models.mixture import Design, calibration_distribution, design, mixture_distribution

    spec = dataclasses.replace(_spec(family, c=3, form="smooth"), zero_bin_n=0.03)
    p = unpack(_theta(spec, RNG), spec)
    n = 30
    d = RNG.uniform(2, 8, n)
    d[::4] = np.nan
    k = RNG.uniform(0.65, 0.94, n)
    f = RNG.uniform(0.01, 1.0, n)
    f[::3] = 0.0
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    pj = {kk: jnp.asarray(v) for kk, v in p.items()}
    got = np.asarray(calibration_distribution(pj, x, spec).log_prob(jnp.asarray(f)))
    dens = np.asarray(mixture_distribution(pj, x, spec).log_prob(jnp.asarray(f)))
    for i in range(n):
        w, loc, scale = _reference_params(p, spec, d[i], k[i])
        if f[i] > 0:
            assert abs(got[i] - dens[i]) < 1e-4
            continue
        cdf = scipy_component(family, loc, scale).cdf(0.03)
        want = np.log(np.sum(w * cdf)) - np.log(0.03)
        assert abs(got[i] - want) < 2e-4 * max(1.0, abs(want)), (i, got[i], want)


def test_spec_for_data_caps_the_depth_degree_and_sets_the_zero_bin():
    f = RNG.uniform(0.1, 1.0, 40)
    d = np.repeat([2.0, 4.0, 8.0, np.nan], 10)
    f[30:] = np.abs(RNG.normal(0.02, 0.01, 10))
    spec = spec_for_data(f, d, depth_degree=3)
    assert spec.depth_degree == 2 and spec.shape_depth_degree == 2  # 3 distinct depths
    assert spec.component_form == "smooth"
    assert spec.zero_bin_n == pytest.approx(0.5 * np.std(f[30:]))
    assert spec_for_data(f, np.where(np.isnan(d), np.nan, 5.0)).depth_degree == 0


def test_specs_of_older_files_read_as_the_shared_form_without_a_zero_bin():
    attrs = _spec("normal").to_attrs()
    for new in ("component_form", "shape_depth_degree", "zero_bin_n", "scale_gap_floor"):
        attrs.pop(new)
    spec = MixtureSpec.from_attrs(attrs)
    assert (spec.component_form, spec.shape_depth_degree, spec.zero_bin_n,
            spec.scale_gap_floor) == ("shared", 1, 0.0, 0.0)
    assert site_shapes(spec)["logit_coef"] == (1, 3)
    with pytest.raises(ValueError, match="component_form"):
        MixtureSpec(component_form="free")
    with pytest.raises(ValueError, match="zero_bin_n"):
        MixtureSpec(zero_bin_n=-1.0)
    for bad in (-0.1, np.nan, 5.0):
        with pytest.raises(ValueError, match="scale_gap_floor"):
            MixtureSpec(scale_gap_floor=bad)


@pytest.mark.parametrize("form", ["shared", "smooth"])
def test_scale_gap_floor_orders_the_components_strictly(form):
    """Every component is at least e^floor times wider than the previous one in every
    cell, whatever the raw gaps (here pushed far negative, where softplus -> 0)."""
    from models.mixture import _jnp_design, mixture_params

    spec = _spec("truncnormal", c=3, form=form, floor=0.2)
    p = unpack(_theta(spec, RNG), spec)
    # raw gaps far negative in every cell: the intercept at -30, the other shape
    # coefficients 0 (the smooth form's gap is W . coef, and W has signed columns)
    for name in ("scale_gap_raw", "nn_scale_gap_raw"):
        g = np.zeros(np.shape(p[name]))
        if g.ndim == 1:  # shared: one raw gap per extra component
            g[:] = -30.0
        else:  # smooth: (extra, shape basis)
            g[:, 0] = -30.0
        p[name] = jnp.asarray(g)
    d = np.array([2.0, 3.3, 5.0, 8.0, np.nan, np.nan])
    k = np.array([0.65, 0.7, 0.8, 0.94, 0.65, 0.94])
    _, _, scale = mixture_params(p, _jnp_design(d, k, spec), spec)
    ratio = np.log(np.asarray(scale)[:, 1:] / np.asarray(scale)[:, :-1])
    np.testing.assert_allclose(ratio, 0.2, atol=1e-5)
    assert spec_for_data([0.2, 0.3, 0.01], [2.0, 4.0, np.nan]).scale_gap_floor == 0.2
