"""The covariate model's fit: SVI or NUTS on the one inference runner
(:mod:`fitting.inference`) over T tissues' calibrations and their covariates, the shared
shape's prior from a model fitted on their pooled rows (``fitting.fit_svi``).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from models.calibration import Calibration
from models.covariate import COVARIATES, DEGREE_SHRINK, CovariateSpec, covariate_model
from models.fitted import DirectionFit, FittedModel
from models.hierarchical import DEFAULT_POPULATION_SCALE, N_TISSUE, check_spec
from models.mixture import MixtureSpec, unpack
from models.site import site_fit_of, with_site_fit

from ..._prepare import interactive, structure_of
from ...config import TRANSFER_NUTS, TRANSFER_SVI, NUTSConfig, SVIConfig
from ...inference import nuts_sampler, run_nuts, run_svi, svi_program
from ..hierarchy import _rows, shape_prior
from ..inputs import check_compatible
from .store import _with_block
from .types import (
    DEFAULT_COVARIATES,
    DEFAULT_OPTIONAL,
    STORED_DRAWS,
    CovariateFit,
    CovariateModel,
    _by_direction,
)

__all__ = ["fit_covariate_model"]

#: Sites a covariate fit returns.
SITES = ("theta", "cov_intercept", "cov_weights", "tau", "phi")


def _model(structure: MixtureSpec, n_tissues: int):
    def model(x, tissue, weight, f, basis, degree_scale, shape_loc, shape_scale, hyper,
              group=None, sigma=None):
        covariate_model(x, tissue, weight, f, spec=structure, n_tissues=n_tissues,
                        basis=basis, degree_scale=degree_scale, shape_loc=shape_loc,
                        shape_scale=shape_scale, hyper_scale=hyper, site_group=group,
                        site_sigma=sigma)

    return model


def _init_values(n_theta: int, n_tissues: int, n_basis: int) -> dict:
    """Data-free start: the pooled shape, no covariate effect, unit latent spread."""
    return {"shape_z": jnp.zeros(n_theta), "cov_b_z": jnp.zeros(N_TISSUE),
            "cov_omega_h": jnp.ones(N_TISSUE), "cov_w_z": jnp.zeros((n_basis, N_TISSUE)),
            "tau_h": jnp.ones(N_TISSUE), "z": jnp.zeros((n_tissues, N_TISSUE))}


@functools.lru_cache(maxsize=8)
def _svi_program(structure, n_theta, n_tissues, n_basis, guide, optimizer, chunk,
                 grouped=False):
    return svi_program(_model(structure, n_tissues), guide=guide,
                       init_values=_init_values(n_theta, n_tissues, n_basis),
                       optimizer=optimizer, chunk=chunk, sites=SITES)


@functools.lru_cache(maxsize=4)
def _nuts_sampler(structure, n_theta, n_tissues, n_basis, nuts: NUTSConfig, progress,
                  grouped=False):
    return nuts_sampler(_model(structure, n_tissues), nuts,
                        init_values=_init_values(n_theta, n_tissues, n_basis),
                        progress=progress)


def fit_covariate_model(
    shape: FittedModel,
    calibrations: Sequence[Calibration],
    covariates: Sequence[dict],
    *,
    names: Sequence[str] = DEFAULT_COVARIATES,
    optional: Sequence[str] | None = None,
    degree: int = 2,
    method: str = "svi",
    svi: SVIConfig = TRANSFER_SVI,
    nuts: NUTSConfig = TRANSFER_NUTS,
    shape_inflation: float = 1.0,
    stored_draws: int = STORED_DRAWS,
    seed: int = 0,
    progress: bool | None = None,
    name: str = "",
) -> CovariateModel:
    """Fit :func:`models.covariate.covariate_model` per direction on T tissues.

    Args:
        shape: a model fitted on the tissues' pooled rows (``fitting.fit_svi(concat(...))``):
            its posterior is the shared shape's prior.
        calibrations: one calibration per tissue (T >= 2; simulated phantoms of a library,
            real calibrations of a lab, or both).
        covariates: one dict per tissue: ``{name: value}`` shared by both directions, or
            ``{direction: {name: value}}`` (the indentation differs by direction).
        names: the covariates the model uses (``models.covariate.COVARIATES``); their span
            is the tissues' (each must vary across the tissues).
        optional: names that may be unknown at prediction time (default: those of
            :data:`DEFAULT_OPTIONAL` among ``names``).
        degree: Legendre degree per covariate.
        method: "svi" or "nuts".
        svi: the SVI settings (:class:`fitting.config.SVIConfig`; default
            :data:`fitting.config.TRANSFER_SVI`, the full-covariance guide).
        nuts: the NUTS settings (:class:`fitting.config.NUTSConfig`; default
            :data:`fitting.config.TRANSFER_NUTS`).
        shape_inflation: factor on the pooled posterior's sd for the shared shape.
        stored_draws: joint draws kept (thinned evenly; the file's size).
        seed: PRNG seed.
        progress: progress bars (default: when stderr is a terminal).
        name: the model's name.

    Raises:
        ValueError: fewer than 2 tissues, a covariate missing or constant over the
            tissues, a calibration the shape cannot take (``check_compatible``).
    """
    if method not in ("svi", "nuts"):
        raise ValueError(f"method: expected 'svi' or 'nuts', got {method!r}")
    if not isinstance(svi, SVIConfig) or not isinstance(nuts, NUTSConfig):
        raise TypeError("svi, nuts: expected a fitting.config.SVIConfig and NUTSConfig")
    cals = list(calibrations)
    if len(cals) < 2 or len(covariates) != len(cals):
        raise ValueError(f"calibrations / covariates: expected one covariate dict per "
                         f"tissue and at least 2 tissues, got {len(cals)} calibrations and "
                         f"{len(covariates)} covariate dicts")
    for c in cals:
        check_compatible(shape, c, min_sweeps=1)
    names = tuple(names)
    if optional is None:
        optional = tuple(n for n in DEFAULT_OPTIONAL if n in names)
    site = site_fit_of(shape, "shape")
    key = jax.random.PRNGKey(seed)
    out_fits, out_cov, info = {}, {}, {}
    for i, (direction, fit) in enumerate(shape.fits.items()):
        check_spec(fit.spec)
        per = [_by_direction(c, shape.fits, f"covariates[{t}]")[direction]
               for t, c in enumerate(covariates)]
        values = np.asarray([[_value(p, n, f"covariates[{t}].{direction}") for n in names]
                             for t, p in enumerate(per)], np.float64)
        spec = CovariateSpec.spanning(names, values, degree, optional)
        basis = spec.basis(values)
        dscale = DEGREE_SHRINK ** (spec.basis_degrees - 1.0)
        loc, sd = shape_prior(fit, shape_inflation)
        rows = _rows(cals, direction, fit.spec, site)
        hyper = np.asarray(DEFAULT_POPULATION_SCALE, np.float64)
        args = (rows.x, rows.tissue, rows.weight, rows.f, jnp.asarray(basis),
                jnp.asarray(dscale), jnp.asarray(loc), jnp.asarray(sd), jnp.asarray(hyper))
        grouped = rows.group is not None
        if grouped:  # the tissues' sweep lines share site factors (models.site)
            args = (*args, rows.group, rows.sigma)
        structure, n_t = structure_of(fit.spec), len(cals)
        k = jax.random.fold_in(key, i)
        if method == "svi":
            program = _svi_program(structure, loc.size, n_t, spec.n_basis, svi.guide,
                                   svi.opt(), svi.chunk, grouped)
            draws, fi = run_svi(program, args, k, svi, n_obs=rows.n,
                                progress=interactive(progress),
                                label=f"covariate SVI {direction}")
            fi = {"method": "svi", **fi}
        else:
            mcmc = _nuts_sampler(structure, loc.size, n_t, spec.n_basis, nuts,
                                 bool(interactive(progress)), grouped)
            res = run_nuts(mcmc, args, k, sites=SITES)
            draws = {s: v.reshape((-1, *v.shape[2:])) for s, v in res.draws.items()}
            fi = {"method": "nuts", **res.info, "n_obs": rows.n}
        total = draws["theta"].shape[0]
        idx = np.linspace(0, total - 1, min(int(stored_draws), total)).round().astype(int)
        theta = draws["theta"][idx]
        out_fits[direction] = DirectionFit(
            fit.spec, {b: v[None] for b, v in unpack(theta, fit.spec).items()}, fit.n_obs)
        out_cov[direction] = CovariateFit(spec, draws["cov_intercept"][idx],
                                          draws["cov_weights"][idx], draws["tau"][idx], n_t)
        phi = draws["phi"].reshape(-1, n_t, N_TISSUE)
        info[direction] = fi | {"phi_mean_by_tissue": phi.mean(0).round(4).tolist(),
                                "tau_mean": draws["tau"].mean(0).round(4).tolist()}
    meta = {"name": name or "covariate model", "synthetic": bool(shape.meta.get("synthetic")),
            "description": f"covariate-conditioned likelihood over {len(cals)} tissues "
                           f"({', '.join(names)})",
            "source": shape.meta.get("source", ""), "tissue": "covariate model",
            "fit_info": {"covariate_fit": info}}
    shared = with_site_fit(FittedModel(out_fits, f"covariate-{method}", shape.grid, meta),
                           site, "carried from the pooled shape model")
    model = CovariateModel(shared, out_cov)
    return _with_block(model)


def _value(p: dict, n: str, where: str) -> float:
    if n not in p or p[n] is None:
        raise ValueError(f"{where}.{n}: the covariate fit needs the {COVARIATES.get(n, n)} "
                         f"of every tissue; it is missing")
    v = float(p[n])
    if not np.isfinite(v):
        raise ValueError(f"{where}.{n}: expected a finite value, got {v}")
    return v
