"""SVI / NUTS fits, ArviZ diagnostics, netCDF persistence and the ``jaxpalp fit`` CLI.

Small data (a known mixture, 15 stiffnesses x 5 conditions x 10 trials) and short runs:
these check behaviour (recovery of the generating density, schema checks), not speed
(benchmarks/bench_fit.py has the timings on the whole campaign).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from fitting import diagnostics, fit_nuts, fit_svi, load, save
from fitting.config import NUTSConfig, SVIConfig
from fitting.data import write_csv
from jaxpalp.grid import Grid
from models import FittedModel, fit_kde, spec_for_data, to_table, validate
from models.fitted import DirectionFit
from models.mixture import Design, design, mixture_distribution, n_params, unpack

KS = np.asarray(Grid.paper().stiffnesses)


def _truth_and_rows(key, n_trials, family="lognormal"):
    """Rows drawn from a known smooth mixture, for both directions."""
    d = np.tile(np.repeat([2.0, 4.0, 6.0, 8.0, np.nan], n_trials), KS.size)
    k = np.repeat(KS, 5 * n_trials)
    spec = spec_for_data(np.full(d.size, 0.3), d, family=family, n_components=2)
    spec = type(spec)(**{**spec.__dict__, "center": -1.0, "spread": 0.6, "nn_center": -3.0,
                         "nn_spread": 0.3})
    rng = np.random.default_rng(11)
    theta = np.zeros(n_params(spec))
    blocks = unpack(theta, spec)
    blocks["loc_coef"][:] = 0.3 * rng.standard_normal(blocks["loc_coef"].shape)
    blocks["log_scale_coef"][0] = -1.2
    blocks["nn_log_scale_coef"][0] = -0.5
    blocks["logit_coef"][0, 0] = -2.0
    blocks["nn_logit_coef"][0, 0] = -2.0
    blocks["scale_gap_raw"][:, 0] = 0.8  # intercepts of the shape basis
    blocks["nn_scale_gap_raw"][:, 0] = 0.8
    x = Design(*(jnp.asarray(a) for a in design(d, k, spec)))
    p = {kk: jnp.asarray(v) for kk, v in blocks.items()}
    direction, f = [], []
    for i, name in enumerate(("lateral", "longitudinal")):
        f.append(np.asarray(mixture_distribution(p, x, spec).sample(jax.random.fold_in(key, i))))
        direction += [name] * d.size
    cal = validate(direction, np.tile(k, 2), np.tile(d, 2), np.concatenate(f).astype(float))
    truth = FittedModel({n: DirectionFit(spec, {kk: v[None, None] for kk, v in blocks.items()})
                         for n in ("lateral", "longitudinal")}, "truth")
    return truth, cal


TRUTH, TRAIN = _truth_and_rows(jax.random.PRNGKey(0), 10)
_, TEST = _truth_and_rows(jax.random.PRNGKey(1), 10)


@pytest.fixture(scope="module")
def svi_model():
    return fit_svi(TRAIN, family="lognormal", n_components=2, progress=False,
                   svi=SVIConfig(max_steps=8000, num_draws=100))


@pytest.fixture(scope="module")
def nuts_model():
    return fit_nuts(TRAIN, family="lognormal", n_components=2, directions=("longitudinal",),
                    nuts=NUTSConfig(num_warmup=100, num_samples=100, num_chains=2,
                                    max_tree_depth=6), mode_rounds=1, progress=False)


def test_svi_recovers_the_generating_density(svi_model):
    fitted = diagnostics.mean_log_predictive_density(svi_model, TEST)
    truth = diagnostics.mean_log_predictive_density(TRUTH, TEST)
    kde = diagnostics.mean_log_predictive_density(fit_kde(TRAIN), TEST)
    for d in ("lateral", "longitudinal"):
        assert fitted[d] >= truth[d] - 0.05, (d, fitted[d], truth[d])
        assert fitted[d] > kde[d], (d, fitted[d], kde[d])  # same data, held-out rows
    assert all(v["converged"] for v in svi_model.meta["fit_info"].values())


def test_nuts_draws_converge_and_agree_with_svi(nuts_model, svi_model):
    fit = nuts_model.fit("longitudinal")
    assert fit.draws["loc_coef"].shape == (2, 100, 16)
    conv = diagnostics.convergence(nuts_model)["longitudinal"]
    # short chains (100 draws): a loose bound here; the 1.01 bar is benchmarks/bench_fit.py
    assert 0.99 < conv["rhat_max"] < 1.15 and conv["ess_bulk_min"] > 20
    a = diagnostics.mean_log_predictive_density(nuts_model, TEST)["longitudinal"]
    b = diagnostics.mean_log_predictive_density(svi_model, TEST)["longitudinal"]
    assert abs(a - b) < 0.05
    assert nuts_model.meta["fit_info"]["longitudinal"]["mode_rounds"] in (0, 1)


def test_laplace_start_is_the_mode_and_curvature_of_numpyros_posterior():
    """The mode search against NumPyro's own log density of the model (an independent
    evaluation): no direction from the mode goes up, and the second difference along
    whitened directions L z matches the Laplace curvature |z|^2."""
    from numpyro.infer.util import log_density

    from fitting._prepare import problems, structure_of
    from fitting.nuts import laplace
    from models.mixture import likelihood_model

    prob = problems(TRAIN, family="lognormal", n_components=2, depth_degree=3,
                    stiffness_degree=3, directions=("longitudinal",))[0]
    mode, cov, info = laplace(prob)
    structure = structure_of(prob.spec)

    @jax.jit
    def logp(theta):
        return log_density(likelihood_model, (prob.x, prob.f), {"spec": structure},
                           {"theta": theta})[0]

    chol = np.linalg.cholesky(cov)
    z = np.random.default_rng(3).standard_normal((8, mode.size))
    at = float(logp(jnp.asarray(mode, jnp.float32)))
    for zi in z:
        step = 0.3 * chol @ zi
        up = float(logp(jnp.asarray(mode + step, jnp.float32)))
        down = float(logp(jnp.asarray(mode - step, jnp.float32)))
        assert up < at and down < at
        curvature = (2 * at - up - down) / 0.3**2
        assert abs(curvature / np.sum(zi**2) - 1) < 0.15, (curvature, np.sum(zi**2))
    assert info["min_eigenvalue"] > 0 and info["iterations"] > 0
    assert info["log_joint"] == pytest.approx(at, rel=1e-5, abs=1e-2)


def test_mode_search_keeps_the_highest_mode_it_finds():
    """The pilot mode search against NumPyro's own log density: Newton from a start far
    from the mode comes back to a point no lower than that start, and the pilot-refined
    mode is never below the first Newton search's."""
    from numpyro.infer.util import log_density

    from fitting._prepare import problems, structure_of
    from fitting.nuts import _explored_mode, laplace
    from models.mixture import likelihood_model, prior

    prob = problems(TRAIN, family="lognormal", n_components=2, depth_degree=3,
                    stiffness_degree=3, directions=("longitudinal",))[0]
    structure = structure_of(prob.spec)

    def logp(theta):
        return float(log_density(likelihood_model, (prob.x, prob.f), {"spec": structure},
                                 {"theta": jnp.asarray(theta, jnp.float32)})[0])

    m, sd = prior(structure)
    start = m + sd * np.random.default_rng(5).standard_normal(m.shape)
    mode, _, info = laplace(prob, start=start)
    assert logp(mode) >= logp(start) and info["log_joint"] == pytest.approx(logp(mode), abs=0.05)
    first = laplace(prob)[2]["log_joint"]
    best, cov, info = _explored_mode(prob, structure,
                                     NUTSConfig(num_chains=2, max_tree_depth=6),
                                     jax.random.PRNGKey(0), 1)
    assert info["log_joint"] >= first - 1e-3 and info["mode_rounds"] in (0, 1)
    assert logp(best) == pytest.approx(info["log_joint"], abs=0.05)
    assert np.all(np.linalg.eigvalsh(cov) > 0)


def test_loo_compare_and_ppc(svi_model, nuts_model):
    tree = diagnostics.to_datatree(nuts_model, TRAIN, "longitudinal", n_draws=30)
    assert tree.attrs == {"method": "nuts", "direction": "longitudinal",
                          "family": nuts_model.fit("longitudinal").spec.family}
    res = diagnostics.loo(nuts_model, TRAIN, "longitudinal", n_draws=30)
    lpd = diagnostics.mean_log_predictive_density(nuts_model, TRAIN)["longitudinal"]
    n = int(np.sum(TRAIN.direction == "longitudinal"))
    assert res.elpd < lpd * n  # leave-one-out is below the in-sample score
    table = diagnostics.compare({"nuts": nuts_model, "svi": svi_model}, TRAIN, "longitudinal",
                                n_draws=30)
    assert set(table.index) == {"nuts", "svi"}
    checks = diagnostics.ppc(svi_model, TRAIN, "lateral", n_draws=50)
    assert checks["p_mean"].shape == (5, 15)
    p = checks["p_mean"].values
    assert np.all((p >= 0) & (p <= 1))
    assert 0.1 < float(np.mean(p)) < 0.9  # a well-specified fit is not biased


def test_save_load_round_trip_and_schema_checks(svi_model, tmp_path):
    path = tmp_path / "model.nc"
    save(svi_model, path)
    back = load(path)
    assert back.method == "svi" and back.grid == svi_model.grid
    for d in ("lateral", "longitudinal"):
        assert back.fit(d).spec == svi_model.fit(d).spec
        for name, a in svi_model.fit(d).draws.items():
            np.testing.assert_array_equal(back.fit(d).draws[name], a)
        t0, t1 = to_table(svi_model, Grid.paper(), d), to_table(back, Grid.paper(), d)
        np.testing.assert_array_equal(np.asarray(t0.means), np.asarray(t1.means))
    assert back.meta["fit_info"]["lateral"]["steps"] == svi_model.meta["fit_info"]["lateral"][
        "steps"]
    import xarray as xr

    dt = xr.open_datatree(path, engine="h5netcdf").load()
    dt.attrs["schema_version"] = 2
    dt.to_netcdf(tmp_path / "v2.nc", engine="h5netcdf")
    with pytest.raises(ValueError, match="schema_version: expected 1, got 2"):
        load(tmp_path / "v2.nc")
    (tmp_path / "junk.nc").write_bytes(b"not a netcdf file")
    with pytest.raises(ValueError, match="not a jaxpalp likelihood-model netCDF file"):
        load(tmp_path / "junk.nc")
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "missing.nc")


def test_cli_fit_writes_a_loadable_model(tmp_path, capsys, svi_model):
    from jaxpalp.cli import main

    csv = tmp_path / "cal.csv"
    write_csv(TRAIN, csv)
    out = tmp_path / "m.nc"
    # the svi_model's family and components: the compiled SVI program is shared with it
    assert main(["fit", str(csv), "--out", str(out), "--method", "svi", "--steps", "500",
                 "--family", "lognormal", "--components", "2"]) == 0
    assert "saved" in capsys.readouterr().out
    model = load(out)
    assert set(model.fits) == {"lateral", "longitudinal"}
    bad = tmp_path / "bad.csv"
    bad.write_text("direction,stiffness_nm_per_rad,prominence_n\nlateral,0.7,0.3\n")
    assert main(["fit", str(bad), "--out", str(out)]) == 2
    assert "missing ['depth_mm']" in capsys.readouterr().err


def test_bad_fit_arguments_raise():
    with pytest.raises(ValueError, match="guide"):
        fit_svi(TRAIN, svi=SVIConfig(guide="flow"))
    with pytest.raises(ValueError, match="chain_method"):
        fit_nuts(TRAIN, nuts=NUTSConfig(chain_method="threads"))
    with pytest.raises(ValueError, match="init: expected one of"):
        fit_nuts(TRAIN, init="map")
    with pytest.raises(TypeError, match="calibration"):
        fit_svi({"prominence_n": [0.1]})
