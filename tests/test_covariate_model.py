"""The covariate-conditioned likelihood (issue 19): its basis and density against numpy /
scipy re-derivations, the zero-shot predictive's moments, the file, the CLI's zero-shot,
and the bad inputs (a map without a needed covariate, covariates outside the span).

Kept small (a tiny library of hand-made calibrations on the shipped model's shape, a few
SVI steps): the fit's quality is measured by benchmarks/eval_transfer.py --covariate.
"""

from __future__ import annotations

import argparse
import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats as st
from numpyro.infer.util import log_density
from scipy.special import eval_legendre

from fitting import transfer as T
from fitting.config import SVIConfig
from models.calibration import validate
from models.covariate import (
    DEGREE_SHRINK,
    MAX_EXTRAPOLATION,
    CovariateSpanWarning,
    CovariateSpec,
    covariate_model,
)
from models.fitted import DirectionFit, FittedModel, read_netcdf, write_netcdf
from models.hierarchical import DEFAULT_POPULATION_SCALE, N_TISSUE, apply_tissue
from models.mixture import (
    Design,
    MixtureSpec,
    design,
    mixture_params,
    n_params,
    spec_for_data,
    unpack,
)

THICK = (22.0, 26.0, 30.0)  # the tiny library's thicknesses (mm)
SPEED = (20.0, 30.0, 25.0)  # ... and sweep speeds (mm/s)


def _cal(rng, scale: float):
    """Hand-made labelled sweeps: 2 per cell at 3 stiffnesses, both directions."""
    rows = []
    for direction, base in (("lateral", 2.0), ("longitudinal", 0.3)):
        for k in (0.65, 0.80, 0.94):
            for d in (2.0, 4.0, 6.0, 8.0, np.nan):
                mean = base * (0.1 if np.isnan(d) else 1.2 - 0.1 * d) * scale
                for _ in range(2):
                    rows.append((direction, k, d, abs(rng.normal(mean, 0.1 * base))))
    d, k, dd, f = (np.asarray(v) for v in zip(*rows, strict=True))
    return validate(d, k, dd, f, source="test", min_trials=1, synthetic=True)


def _shape(cals, rng) -> FittedModel:
    """A small shared shape (one truncated-normal component, degree 1 in d and K) with
    draws near the data's scale: one small program to compile for both directions."""
    from models.calibration import concat

    pool = concat(cals)
    fits = {}
    for direction in ("lateral", "longitudinal"):
        sub = pool.where_direction(direction)
        spec = spec_for_data(sub.prominence_n, sub.depth_mm, n_components=1, depth_degree=1,
                             stiffness_degree=1)
        theta = rng.normal(0.0, 0.05, (1, 16, n_params(spec)))
        theta[..., n_params(spec) // 2:] -= 0.5  # narrower components than the spread
        fits[direction] = DirectionFit(spec, {k: np.asarray(v) for k, v in
                                              unpack(theta, spec).items()})
    return FittedModel(fits, "test", meta={"name": "small shape", "synthetic": True})


NAMES = ("thickness_mm", "speed_mm_s", "shear_modulus_kpa")


@pytest.fixture(scope="module")
def library():
    rng = np.random.default_rng(0)
    cals = [_cal(rng, 1.0 + 0.03 * (t - 25.0)) for t in THICK]
    covs = [{"thickness_mm": t, "speed_mm_s": s, "shear_modulus_kpa": 10.0 + i}
            for i, (t, s) in enumerate(zip(THICK, SPEED, strict=True))]
    return _shape(cals, rng), cals, covs


@pytest.fixture(scope="module")
def fit_result(library):
    """A few MAP steps (the delta guide: one draw; compiles in half the time of a normal
    guide): the fit runs and stores what it should."""
    shape, cals, covs = library
    return T.fit_covariate_model(shape, cals, covs, names=NAMES,
                                 optional=("shear_modulus_kpa",),
                                 svi=SVIConfig(guide="delta", max_steps=40, chunk=20), seed=0)


@pytest.fixture(scope="module")
def fitted(library):
    """A covariate model with random joint draws (S = 16) on the library's span: the
    predictive's tests need posterior spread, not a converged fit."""
    shape, cals, covs = library
    rng = np.random.default_rng(5)
    spec = CovariateSpec(NAMES, (22.0, 20.0, 10.0), (30.0, 30.0, 12.0), 2,
                         ("shear_modulus_kpa",))
    fits = {d: T.CovariateFit(spec, rng.normal(0, 0.3, (16, N_TISSUE)),
                              rng.normal(0, 0.2, (16, spec.n_basis, N_TISSUE)),
                              rng.uniform(0.1, 0.5, (16, N_TISSUE)), 3)
            for d in ("lateral", "longitudinal")}
    return T.CovariateModel(shape, fits), cals, covs


# -- the model ------------------------------------------------------------------------


def test_basis_is_legendre_of_the_scaled_covariates():
    rng = np.random.default_rng(1)
    spec = CovariateSpec(("thickness_mm", "speed_mm_s"), (20.0, 15.0), (35.0, 32.0), 3)
    c = np.stack([rng.uniform(20, 35, 9), rng.uniform(15, 32, 9)], axis=1)
    u = np.stack([2 * (c[:, 0] - 20) / 15 - 1, 2 * (c[:, 1] - 15) / 17 - 1], axis=1)
    want = np.concatenate([eval_legendre(q, u[:, [j]]) for j in range(2) for q in (1, 2, 3)],
                          axis=1)
    np.testing.assert_allclose(spec.basis(c), want, rtol=1e-12, atol=1e-12)
    assert spec.basis_degrees.tolist() == [1, 2, 3, 1, 2, 3]


def test_covariate_density_matches_scipy():
    """log density at fixed latents = normal / half-normal priors + a masked sum of scipy
    mixtures, with phi = b + B(c) W + tau z re-derived in numpy."""
    rng = np.random.default_rng(7)
    spec = MixtureSpec(family="lognormal", n_components=2, depth_degree=2, stiffness_degree=3,
                       center=-1.0, spread=0.7, nn_center=-3.0, nn_spread=0.4)
    n, n_t = 30, 3
    d = rng.uniform(2, 8, n)
    d[rng.random(n) < 0.3] = np.nan
    k = rng.uniform(0.65, 0.94, n)
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    tissue = rng.integers(0, n_t, n)
    weight = (rng.random(n) < 0.8).astype(float)
    f = rng.lognormal(-1.0, 0.5, n)
    cspec = CovariateSpec(("thickness_mm", "nodule_diameter_mm"), (20.0, 8.0), (35.0, 16.0))
    cov = np.stack([rng.uniform(20, 35, n_t), rng.uniform(8, 16, n_t)], axis=1)
    basis = cspec.basis(cov)
    dscale = DEGREE_SHRINK ** (cspec.basis_degrees - 1.0)
    hyper = np.asarray(DEFAULT_POPULATION_SCALE)
    p, nb = n_params(spec), cspec.n_basis
    shape_loc, shape_scale = rng.normal(0, 0.3, p), rng.uniform(0.05, 0.2, p)
    lat = {"shape_z": rng.normal(size=p), "cov_b_z": rng.normal(size=N_TISSUE),
           "cov_omega_h": rng.uniform(0.2, 2, N_TISSUE), "cov_w_z": rng.normal(size=(nb, 7)),
           "tau_h": rng.uniform(0.2, 2, N_TISSUE), "z": rng.normal(size=(n_t, N_TISSUE))}
    kw = dict(spec=spec, n_tissues=n_t, basis=jnp.asarray(basis),
              degree_scale=jnp.asarray(dscale), shape_loc=jnp.asarray(shape_loc),
              shape_scale=jnp.asarray(shape_scale), hyper_scale=jnp.asarray(hyper))
    data = (x, jnp.asarray(tissue), jnp.asarray(weight), jnp.asarray(f))
    lp = jax.jit(lambda v: log_density(covariate_model, data, kw, v)[0])(
        {a: jnp.asarray(v) for a, v in lat.items()})
    theta = shape_loc + shape_scale * lat["shape_z"]
    w_cov = (hyper * lat["cov_omega_h"])[None, :] * dscale[:, None] * lat["cov_w_z"]
    u = 2 * (cov - np.array([20.0, 8.0])) / np.array([15.0, 8.0]) - 1
    b_np = np.concatenate([eval_legendre(q, u[:, [j]]) for j in range(2) for q in (1, 2)], 1)
    phi = hyper * lat["cov_b_z"] + b_np @ w_cov + hyper * lat["tau_h"] * lat["z"]
    want = sum(st.norm.logpdf(lat[a]).sum() for a in ("shape_z", "cov_b_z", "cov_w_z", "z"))
    want += sum(st.halfnorm.logpdf(lat[a]).sum() for a in ("cov_omega_h", "tau_h"))
    for t in range(n_t):
        moved = apply_tissue(unpack(jnp.asarray(theta), spec), phi[t], spec)
        lg, loc, sc = (np.asarray(a[np.asarray(x.cell)], np.float64)
                       for a in mixture_params(moved, x, spec))
        w = np.exp(lg - lg.max(axis=1, keepdims=True))
        w /= w.sum(axis=1, keepdims=True)
        dens = np.sum(w * st.lognorm.pdf(f[:, None], s=sc, scale=np.exp(loc)), axis=1)
        want += np.sum(np.where(tissue == t, weight * np.log(dens), 0.0))
    np.testing.assert_allclose(float(lp), want, rtol=1e-4)


def test_spec_refuses_bad_fields():
    with pytest.raises(ValueError, match="covariates.names"):
        CovariateSpec(("colour",), (0.0,), (1.0,))
    with pytest.raises(ValueError, match="covariates.speed_mm_s: expected a span"):
        CovariateSpec(("speed_mm_s",), (30.0,), (30.0,))
    with pytest.raises(ValueError, match="covariates.degree"):
        CovariateSpec(("speed_mm_s",), (20.0,), (30.0,), degree=0)
    with pytest.raises(ValueError, match="covariates.optional"):
        CovariateSpec(("speed_mm_s",), (20.0,), (30.0,), optional=("thickness_mm",))
    spec = CovariateSpec(("speed_mm_s", "thickness_mm"), (20.0, 22.0), (30.0, 30.0), 2,
                         ("thickness_mm",))
    assert CovariateSpec.from_dict(spec.to_dict()) == spec


# -- fit, predictive, file -------------------------------------------------------------


def test_fit_draws_and_library_span(fit_result, tmp_path):
    cm = fit_result
    for d, cf in cm.fits.items():
        assert cf.covariates.names == NAMES
        assert cf.covariates.lo == (22.0, 20.0, 10.0) and cf.covariates.hi == (30.0, 30.0, 12.0)
        assert cf.weights.shape == (1, 6, N_TISSUE) and np.all(cf.tau > 0)
        assert cm.shape.fit(d).n_draws == 1 and cf.n_tissues == 3
        assert cm.shape.fit(d).spec.n_components == 1
        info = cm.shape.meta["fit_info"]["covariate_fit"][d]
        assert info["steps"] == 40 and np.shape(info["phi_mean_by_tissue"]) == (3, N_TISSUE)
    assert cm.needs()["lateral"] == ("thickness_mm", "speed_mm_s")
    T.save_covariate_model(cm, tmp_path / "fit.nc")  # the fit's own block reads back
    assert T.load_covariate_model(tmp_path / "fit.nc").fits["lateral"].covariates == \
        cm.fits["lateral"].covariates


def test_zero_shot_predictive_moments_match_numpy(fitted):
    """The node mixture's phi has the mean E[b + B(c) W] and the variance Var[b + B(c) W]
    + E[tau^2] over the posterior draws (numpy), and population_for is its normal."""
    cm, _, _ = fitted
    c = {"thickness_mm": 27.0, "speed_mm_s": 24.0, "shear_modulus_kpa": 11.0}
    pops = T.population_for(cm, c, n=4096, seed=3)
    for d, cf in cm.fits.items():
        b = cf.covariates.basis(np.array([27.0, 24.0, 11.0]))
        mean_s = cf.intercept + np.einsum("i,sip->sp", b, cf.weights)
        np.testing.assert_allclose(pops[d].loc, mean_s.mean(0), atol=0.02 * cf.tau.max())
        sd = np.sqrt(mean_s.var(0) + (cf.tau ** 2).mean(0))
        np.testing.assert_allclose(pops[d].scale, sd, rtol=0.05)
    zs = T.zero_shot(cm, c, n_nodes=32, seed=3)
    assert zs.method == "covariate-zero-shot"
    for d in cm.fits:
        fit = zs.fit(d)
        assert fit.n_draws == 32 and fit.spec == cm.shape.fit(d).spec
        idx, phi = T.phi_draws(cm, c, 32, seed=3)[d]
        shape = {k: v[idx] for k, v in cm.shape.fit(d).flat_draws().items()}
        want = apply_tissue(shape, phi, fit.spec)
        for k, v in fit.flat_draws().items():
            np.testing.assert_allclose(v, np.asarray(want[k]), rtol=1e-5, atol=1e-6)


def test_unknown_modulus_is_integrated_over_the_span(fitted):
    """An optional covariate left out: phi's mean is the average over the span (Gauss-
    Legendre quadrature in numpy) and its spread at least the known-modulus spread."""
    cm, _, _ = fitted
    known = {"thickness_mm": 27.0, "speed_mm_s": 24.0}
    pops = T.population_for(cm, known, n=4096, seed=1)
    nodes, wts = np.polynomial.legendre.leggauss(8)
    for d, cf in cm.fits.items():
        mod = 10.0 + (nodes + 1.0)  # the span [10, 12]
        b = cf.covariates.basis(np.stack([np.full(8, 27.0), np.full(8, 24.0), mod], 1))
        mean = np.einsum("q,qi,sip->p", wts / 2, b, cf.weights) / cf.n_draws + \
            cf.intercept.mean(0)
        np.testing.assert_allclose(pops[d].loc, mean, atol=0.02 * cf.tau.max())
    pk = T.population_for(cm, known | {"shear_modulus_kpa": 11.0}, n=4096, seed=1)
    for d in cm.fits:  # more spread in all (per parameter it is within the QMC noise)
        assert np.sum(np.square(pops[d].scale)) > np.sum(np.square(pk[d].scale))


def test_file_round_trip_and_a_plain_model_is_refused(fitted, tmp_path):
    cm, _, _ = fitted
    T.save_covariate_model(cm, tmp_path / "cov.nc")
    back = T.load_covariate_model(tmp_path / "cov.nc")
    for d, cf in cm.fits.items():
        assert back.fits[d].covariates == cf.covariates
        np.testing.assert_allclose(back.fits[d].weights, cf.weights, rtol=1e-5, atol=1e-9)
        np.testing.assert_allclose(back.fits[d].tau, cf.tau, rtol=1e-5)
    with pytest.raises(ValueError, match="not a covariate model"):
        T.covariate_model_of(cm.shape.__class__(cm.shape.fits, "svi"), "plain")
    shipped = T.load_default_covariate_model()  # the package data reads back, named
    assert shipped.shape.meta["synthetic"] and set(shipped.fits) == {"lateral",
                                                                     "longitudinal"}
    assert shipped.fits["lateral"].covariates.names == T.DEFAULT_COVARIATES
    bad = read_netcdf(tmp_path / "cov.nc")
    bad.meta["fit_info"]["covariate"]["schema_version"] = 99
    write_netcdf(bad, tmp_path / "bad.nc")
    with pytest.raises(ValueError, match="covariate: schema_version: expected 1"):
        T.load_covariate_model(tmp_path / "bad.nc")


# -- bad inputs --------------------------------------------------------------------------


def test_missing_and_out_of_span_covariates(fitted):
    cm, cals, covs = fitted
    with pytest.raises(ValueError, match="speed_mm_s: the model needs the sweep speed"):
        T.zero_shot(cm, {"thickness_mm": 27.0})
    with pytest.warns(CovariateSpanWarning, match="thickness_mm: outside the library's span"):
        T.population_for(cm, {"thickness_mm": 31.0, "speed_mm_s": 24.0}, n=64)
    far = 30.0 + (MAX_EXTRAPOLATION + 0.1) * 8.0
    with pytest.raises(ValueError, match="does not extrapolate that far"):
        T.zero_shot(cm, {"thickness_mm": far, "speed_mm_s": 24.0})
    with pytest.warns(CovariateSpanWarning):  # asked for: extrapolates, with a warning
        T.population_for(cm, {"thickness_mm": far, "speed_mm_s": 24.0}, n=64,
                         extrapolate=True)
    with pytest.raises(ValueError, match="finite"):
        T.zero_shot(cm, {"thickness_mm": float("nan"), "speed_mm_s": 24.0})
    with pytest.raises(ValueError, match="expected a span lo < hi"):  # a constant covariate
        T.fit_covariate_model(cm.shape, cals, [c | {"speed_mm_s": 30.0} for c in covs],
                              names=("speed_mm_s",), svi=SVIConfig(max_steps=1))
    with pytest.raises(ValueError, match=r"covariates\[1\].lateral.thickness_mm"):
        T.fit_covariate_model(cm.shape, cals, [covs[0], {"speed_mm_s": 1.0}, covs[2]],
                              names=("thickness_mm",), svi=SVIConfig(max_steps=1))


def _map(tmp_path, **changes):
    from jaxpalp.lab.phantom_map import default_map

    doc = default_map().to_dict() | changes
    p = tmp_path / "map.json"
    p.write_text(json.dumps(doc))
    return p


def test_covariates_from_a_phantom_map(tmp_path):
    from jaxpalp.lab.phantom_map import default_map

    m = default_map()
    doc = m.to_dict()
    doc["thickness_mm"] = 28.0
    doc["tissue"] = dict(doc.get("tissue", {}), shear_modulus_kpa=11.5)
    p = tmp_path / "m.json"
    p.write_text(json.dumps(doc))
    c = T.covariates_from_map(p, speed_mm_s=20.0, indentation_mm={"longitudinal": 3.5})
    assert c["lateral"]["thickness_mm"] == 28.0 and c["lateral"]["speed_mm_s"] == 20.0
    assert c["lateral"]["nodule_diameter_mm"] == m.nodules[0].diameter_mm
    assert c["lateral"]["indentation_mm"] == 25.0 and c["longitudinal"]["indentation_mm"] == 3.5
    assert c["longitudinal"]["shear_modulus_kpa"] == 11.5


def test_map_without_nodules_lacks_the_diameter(tmp_path):
    """A map without nodules says nothing of their diameter: a model that needs it
    refuses, naming the covariate."""
    c = T.covariates_from_map(_map(tmp_path, nodules=[], sweep_lines=[]))
    assert c["lateral"]["nodule_diameter_mm"] is None
    spec = CovariateSpec(("nodule_diameter_mm",), (9.0,), (16.0,))
    with pytest.raises(ValueError, match="nodule_diameter_mm: the model needs the nodule "
                                         "diameter"):
        spec.as_array(c["lateral"])


def _args(tmp_path, **kw):
    base = dict(source=None, new_calibration=None, out=str(tmp_path / "zs.nc"), phantom=None,
                speed_mm_s=None, lateral_indentation_mm=None, longitudinal_indentation_mm=None,
                modulus_kpa=None, extrapolate=False, nodes=8, method="svi", guide="mvn",
                population=None, seed=0, max_steps=10, num_warmup=5, num_samples=5,
                num_chains=1, name="")
    return argparse.Namespace(**(base | kw))


def test_cli_zero_shot_from_a_phantom_map(fitted, tmp_path, capsys):
    from jaxpalp.cli import transfer as cli

    cm, _, _ = fitted
    T.save_covariate_model(cm, tmp_path / "cov.nc")
    doc = json.loads(_map(tmp_path).read_text())
    doc["thickness_mm"] = 27.0
    del doc["simulation"]["shear_modulus_kpa"]  # the lab does not know its modulus
    (tmp_path / "m27.json").write_text(json.dumps(doc))
    with warnings.catch_warnings():
        warnings.simplefilter("error", CovariateSpanWarning)  # inside the span: no warning
        assert cli.run(_args(tmp_path, source=str(tmp_path / "cov.nc"),
                             phantom=str(tmp_path / "m27.json"), speed_mm_s=24.0)) == 0
    out = capsys.readouterr().out
    assert "zero-shot model" in out and "shear_modulus_kpa unknown" in out
    zs = read_netcdf(tmp_path / "zs.nc")
    assert zs.method == "covariate-zero-shot" and zs.fit("lateral").n_draws == 8
    with pytest.raises(SystemExit, match="NEW_CALIBRATION, --phantom"):
        cli.run(_args(tmp_path, source=str(tmp_path / "cov.nc")))
    with pytest.raises(ValueError, match="not a covariate model"):
        write_netcdf(FittedModel(cm.shape.fits, "svi"), tmp_path / "plain.nc")
        cli.run(_args(tmp_path, source=str(tmp_path / "plain.nc"),
                      phantom=str(tmp_path / "m27.json")))
