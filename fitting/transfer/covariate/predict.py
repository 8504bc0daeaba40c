r"""Prediction from a covariate model: a new tissue's phi, the zero-shot model of a described
phantom, the population prior of a few-shot transfer.

- :func:`zero_shot`: a :class:`models.FittedModel` for a new phantom from its covariates
  alone. The latent tissue effect is *integrated out as a mixture over quadrature nodes*:
  draw s of the model pairs posterior draw s of (theta, b, W, tau) with node z_s of a
  scrambled Sobol sequence mapped through the normal quantile (randomised quasi-Monte
  Carlo over N(0, I_7)), phi_s = b_s + B(c) W_s + tau_s z_s, and ``predictive_table``'s
  equal-weight mixture over the draws is then the predictive with the latent effect
  marginalised. Not a moment-matched widening: the tissue parameters move the mixture's
  location, contrast and noise *jointly* and the prominence's family is a truncated
  normal, so a widened single density would misplace mass near F = 0 and lose the
  correlation of offset with noise; the node mixture keeps both, and needs no change of
  the controller's tables (they already are mixtures over draws).
- :func:`population_for`: the moment-matched normal of the same predictive of phi, the
  population prior of :func:`fitting.transfer.transfer`; :func:`few_shot_transfer` is
  the transfer with it (the shared shape and the covariates' prediction).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from models.calibration import Calibration
from models.fitted import DirectionFit, FittedModel
from models.hierarchical import N_TISSUE, PopulationPrior, apply_tissue_theta
from models.mixture import pack, unpack
from models.site import site_fit_of, with_site_fit

from .types import CovariateModel, _by_direction, _jsonable

__all__ = ["few_shot_transfer", "phi_draws", "population_for", "zero_shot"]


def _nodes(n: int, dim: int, seed: int) -> np.ndarray:
    """n scrambled-Sobol points in (0, 1)^dim (randomised QMC; plain uniform if n is not
    a power of two would unbalance Sobol, so the first n of 2^ceil(log2 n) are used)."""
    from scipy.stats import qmc

    m = int(np.ceil(np.log2(max(int(n), 1))))
    u = qmc.Sobol(d=dim, scramble=True, seed=int(seed)).random_base2(m)[: int(n)]
    return np.clip(u, 1e-6, 1 - 1e-6)


def phi_draws(model: CovariateModel, covariates: dict, n: int, *, seed: int = 0,
              where: str = "covariates",
              extrapolate: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Draws of a new tissue's phi under the covariate model (module docstring);
    ``extrapolate``: warn instead of refusing covariates far outside the span.

    Returns:
        direction -> (index of the paired shape draw, shape (n,); phi, shape (n, 7)).

    Raises:
        ValueError: a required covariate missing, or one too far outside the span
            (:meth:`models.covariate.CovariateSpec.check_span`; warns when outside).
    """
    from scipy.stats import norm

    per = _by_direction(covariates, model.fits, where)
    out = {}
    for i, (d, cf) in enumerate(model.fits.items()):
        spec = cf.covariates
        c = spec.as_array(per[d], f"{where}.{d}" if len(model.fits) > 1 else where,
                          extrapolate=extrapolate)
        unknown = np.flatnonzero(~np.isfinite(c))
        u = _nodes(n, N_TISSUE + unknown.size, seed + 7919 * i)
        z = norm.ppf(u[:, :N_TISSUE])
        cc = np.broadcast_to(c, (u.shape[0], c.size)).copy()
        lo, hi = np.asarray(spec.lo), np.asarray(spec.hi)
        for j, col in enumerate(unknown):  # an unknown optional covariate: uniform on span
            cc[:, col] = lo[col] + u[:, N_TISSUE + j] * (hi[col] - lo[col])
        # node j pairs with draw j S // n: equal contiguous blocks of Sobol nodes per draw
        # (a block of 2^k nodes is itself balanced), or n evenly spaced draws if n <= S
        idx = (np.arange(u.shape[0]) * cf.n_draws) // u.shape[0]
        basis = spec.basis(cc)
        phi = (cf.intercept[idx] + np.einsum("si,sip->sp", basis, cf.weights[idx])
               + cf.tau[idx] * z)
        out[d] = (idx, phi)
    return out


def zero_shot(model: CovariateModel, covariates: dict, *, n_nodes: int = 32, seed: int = 0,
              extrapolate: bool = False, name: str = "",
              description: str = "") -> FittedModel:
    """A likelihood model for a described phantom with no sweeps (module docstring).

    Args:
        model: the covariate model.
        covariates: the phantom's (``{name: value}`` or by direction;
            :func:`covariates_from_map`).
        n_nodes: latent-effect nodes = draws of the returned model (use
            ``predictive_table(..., n_draws=n_nodes)`` to integrate them all).
        seed: the nodes' scrambling.
        extrapolate: accept covariates beyond ``models.covariate.MAX_EXTRAPOLATION`` of
            the library's span (with a warning) instead of refusing them.
        name, description: provenance.

    Returns:
        A :class:`models.FittedModel` (method "covariate-zero-shot"); ``fit_info`` holds
        the covariates and the phi predictive's mean and sd per direction, and carries
        the population prior (:func:`population_for`) so that a later few-shot transfer
        from its *shape* can use it.
    """
    if int(n_nodes) < 1:
        raise ValueError(f"n_nodes: expected >= 1, got {n_nodes}")
    draws = phi_draws(model, covariates, int(n_nodes), seed=seed, extrapolate=extrapolate)
    fits, info = {}, {}
    for d, (idx, phi) in draws.items():
        sf = model.shape.fit(d)
        theta = _packed(sf)[idx]
        moved = np.asarray(apply_tissue_theta(jnp.asarray(theta), jnp.asarray(phi), sf.spec),
                           np.float64)
        fits[d] = DirectionFit(sf.spec, {b: v[None] for b, v in
                                         unpack(moved, sf.spec).items()}, sf.n_obs)
        info[d] = {"phi_mean": phi.mean(0).round(5).tolist(),
                   "phi_sd": phi.std(0).round(5).tolist()}
    meta = {"name": name or "zero-shot", "synthetic": bool(model.shape.meta.get("synthetic")),
            "description": description or "zero-shot from a covariate model (no sweeps)",
            "source": model.shape.meta.get("name", ""), "tissue": "",
            "fit_info": {"zero_shot": {"covariates": _jsonable(covariates), "nodes":
                                       int(n_nodes), "integration": "sobol-node mixture",
                                       "by_direction": info}}}
    out = FittedModel(fits, "covariate-zero-shot", model.shape.grid, meta)
    return with_site_fit(out, site_fit_of(model.shape, "covariate model"),
                         "carried from the covariate model")


def population_for(model: CovariateModel, covariates: dict, *, n: int = 1024,
                   seed: int = 0, extrapolate: bool = False) -> dict[str, PopulationPrior]:
    """The population prior of a new tissue with these covariates: the moment-matched
    normal of :func:`phi_draws` (mean, sd over ``n`` node x posterior draws)."""
    out = {}
    for d, (_, phi) in phi_draws(model, covariates, n, seed=seed,
                                 extrapolate=extrapolate).items():
        out[d] = PopulationPrior(tuple(phi.mean(0)), tuple(np.maximum(phi.std(0), 1e-3)),
                                 model.fits[d].n_tissues)
    return out


def few_shot_transfer(model: CovariateModel, covariates: dict, new_calibration: Calibration,
                      *, extrapolate: bool = False, **kw) -> FittedModel:
    """Few-shot transfer with covariates: :func:`fitting.transfer.transfer` of the shared
    shape with :func:`population_for`'s prior (keyword arguments go to ``transfer``)."""
    from ..api import transfer

    pops = population_for(model, covariates, seed=int(kw.get("seed", 0)),
                          extrapolate=extrapolate)
    out = transfer(model.shape, new_calibration, population=pops, **kw)
    meta = dict(out.meta)
    fi = dict(meta.get("fit_info") or {})
    fi["covariates"] = _jsonable(covariates)
    meta["fit_info"] = fi
    return dataclasses.replace(out, meta=meta)


def _packed(fit: DirectionFit) -> np.ndarray:
    return np.asarray(pack({k: np.asarray(v, np.float64) for k, v in
                            fit.flat_draws().items()}, fit.spec), np.float64)
