"""Diagnostics of fitted likelihoods through ArviZ 1.x (``xarray.DataTree``).

It uses ArviZ's computational parts (``arviz_base``, ``arviz_stats``) directly, so that
``import fitting`` does not load ``arviz_plots`` and with it matplotlib (an optional extra).

- :func:`to_datatree`: a fit and its calibration rows as an ArviZ DataTree (groups
  ``posterior`` with one variable per parameter block, ``log_likelihood`` and
  ``observed_data`` with the site ``F`` over ``obs``).
- :func:`convergence`: R-hat (rank-normalised) and bulk / tail ESS per direction.
- :func:`loo` / :func:`compare`: PSIS-LOO and its comparison across families and
  numbers of components (``arviz_stats.loo`` / ``compare``). SVI draws are from the
  guide, not the posterior: their PSIS-LOO is an approximation (Pareto k says how good).
- :func:`ppc`: posterior predictive checks per (condition, stiffness) cell: Bayesian
  p-values P(T(F_rep) >= T(F)) of the cell mean and standard deviation.
- :func:`mean_log_predictive_density`: per-observation held-out score of a fitted
  mixture (posterior predictive) or of the KDE route, on the same rows.
"""

from __future__ import annotations

import warnings

import arviz_base
import arviz_stats
import jax
import numpy as np
import xarray as xr

from jaxpalp.grid import DIRECTIONS
from models.calibration import Calibration, condition_label
from models.fitted import FittedModel
from models.kde import KDEModel
from models.mixture import Design, batched_log_prob, design, mixture_distribution


def _rows(calibration: Calibration, direction: str) -> Calibration:
    sub = calibration.where_direction(direction)
    if len(sub) == 0:
        raise ValueError(f"calibration: no rows for direction {direction!r}")
    return sub


def to_datatree(
    fitted: FittedModel, calibration: Calibration, direction: str, n_draws: int | None = None
) -> xr.DataTree:
    """ArviZ DataTree of one direction's fit, with the pointwise log-likelihood of ``F``.

    Args:
        fitted: the fitted model.
        calibration: rows to evaluate the log-likelihood on (usually the fitting rows).
        direction: "lateral" or "longitudinal".
        n_draws: keep this many draws per chain (evenly spaced); default all.
    """
    fit = fitted.fit(direction)
    sub = _rows(calibration, direction)
    draws = fit.draws
    n_chain, n_draw = next(iter(draws.values())).shape[:2]
    if n_draws is not None and n_draws < n_draw:
        idx = np.linspace(0, n_draw - 1, n_draws).round().astype(int)
        draws = {k: v[:, idx] for k, v in draws.items()}
        n_draw = idx.size
    flat = {k: v.reshape((-1, *v.shape[2:])) for k, v in draws.items()}
    ll = np.asarray(
        batched_log_prob(flat, fit.spec, sub.prominence_n, sub.depth_mm,
                         sub.stiffness_nm_per_rad)
    ).reshape(n_chain, n_draw, -1)
    dims = {k: [f"{k}_dim_{i}" for i in range(v.ndim - 2)] for k, v in draws.items()}
    dims["F"] = ["obs"]
    return arviz_base.from_dict(
        {
            "posterior": dict(draws),
            "log_likelihood": {"F": ll},
            "observed_data": {"F": sub.prominence_n},
            "constant_data": {
                "depth_mm": sub.depth_mm, "stiffness_nm_per_rad": sub.stiffness_nm_per_rad,
            },
        },
        dims=dims | {"depth_mm": ["obs"], "stiffness_nm_per_rad": ["obs"]},
        attrs={"/": {"method": fitted.method, "direction": direction, "family": fit.spec.family}},
    )


def convergence(fitted: FittedModel) -> dict[str, dict[str, float]]:
    """Worst R-hat and smallest bulk / tail ESS over all parameters, per direction.

    Returns:
        ``{direction: {"rhat_max": ..., "ess_bulk_min": ..., "ess_tail_min": ...,
        "n_chains": ..., "n_draws": ...}}``; R-hat is NaN with a single chain.
    """
    out = {}
    for d, fit in fitted.fits.items():
        post = arviz_base.from_dict({"posterior": dict(fit.draws)})
        n_chain, n_draw = next(iter(fit.draws.values())).shape[:2]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            rhat = arviz_stats.rhat(post) if n_chain > 1 else None
            bulk = arviz_stats.ess(post, method="bulk")
            tail = arviz_stats.ess(post, method="tail")

        def worst(res, fn):
            ds = res.to_dataset() if isinstance(res, xr.DataTree) else res
            if isinstance(res, xr.DataTree) and "posterior" in res.children:
                ds = res["posterior"].to_dataset()
            return fn(np.asarray([float(fn(np.asarray(ds[v]))) for v in ds.data_vars]))

        out[d] = {
            "rhat_max": float(worst(rhat, np.max)) if rhat is not None else float("nan"),
            "ess_bulk_min": float(worst(bulk, np.min)),
            "ess_tail_min": float(worst(tail, np.min)),
            "n_chains": int(n_chain),
            "n_draws": int(n_draw),
        }
    return out


def loo(fitted: FittedModel, calibration: Calibration, direction: str,
        n_draws: int | None = 250):
    """PSIS-LOO (``arviz_stats.loo``) of one direction on its rows (``n_draws`` per chain)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return arviz_stats.loo(to_datatree(fitted, calibration, direction, n_draws))


def compare(models: dict[str, FittedModel], calibration: Calibration, direction: str,
            n_draws: int | None = 250):
    """``arviz.compare`` of several fits (e.g. families, component counts) by PSIS-LOO.

    Returns:
        ArviZ's comparison table (a pandas DataFrame, best first).
    """
    trees = {name: to_datatree(m, calibration, direction, n_draws) for name, m in models.items()}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return arviz_stats.compare(trees)


def ppc(
    fitted: FittedModel, calibration: Calibration, direction: str, *, n_draws: int = 200,
    seed: int = 0,
) -> xr.Dataset:
    """Posterior predictive checks per (condition, stiffness) cell of one direction.

    For each of ``n_draws`` posterior draws, a replicate of every calibration row is drawn
    from the fitted mixture; per cell, the replicates' mean and sd are compared with the
    observed ones.

    Returns:
        Dataset (condition, stiffness) with ``obs_mean``, ``obs_sd``, ``rep_mean`` (mean
        of the replicate means), ``p_mean`` = P(mean(F_rep) >= mean(F)) and ``p_sd``
        likewise; p-values near 0 or 1 flag a misfit cell.
    """
    fit = fitted.fit(direction)
    sub = _rows(calibration, direction)
    draws = fit.thinned(n_draws)
    x = Design(*(jax.numpy.asarray(a) for a in design(sub.depth_mm, sub.stiffness_nm_per_rad,
                                                        fit.spec)))
    keys = jax.random.split(jax.random.PRNGKey(seed), next(iter(draws.values())).shape[0])

    @jax.jit
    def one(key, p):
        return mixture_distribution(p, x, fit.spec).sample(key)

    rep = np.asarray(jax.vmap(one)(keys, {k: jax.numpy.asarray(v) for k, v in draws.items()}))
    ks = sub.stiffnesses()
    conds = [*sub.depths(), np.nan]
    shape = (len(conds), ks.size)
    out = {n: np.full(shape, np.nan) for n in ("obs_mean", "obs_sd", "rep_mean", "p_mean",
                                               "p_sd")}
    for j, d in enumerate(conds):
        in_c = np.isnan(sub.depth_mm) if np.isnan(d) else sub.depth_mm == d
        for i, k in enumerate(ks):
            m = in_c & (sub.stiffness_nm_per_rad == k)
            if m.sum() < 2:
                continue
            y, r = sub.prominence_n[m], rep[:, m]
            out["obs_mean"][j, i], out["obs_sd"][j, i] = y.mean(), y.std(ddof=1)
            out["rep_mean"][j, i] = r.mean()
            out["p_mean"][j, i] = np.mean(r.mean(axis=1) >= y.mean())
            out["p_sd"][j, i] = np.mean(r.std(axis=1, ddof=1) >= y.std(ddof=1))
    return xr.Dataset(
        {n: (("condition", "stiffness"), v) for n, v in out.items()},
        coords={"condition": [condition_label(d) for d in conds],
                "depth_mm": ("condition", np.asarray(conds, float)), "stiffness": ks},
        attrs={"direction": direction, "n_draws": int(rep.shape[0])},
    )


def mean_log_predictive_density(
    model: FittedModel | KDEModel, calibration: Calibration, n_draws: int = 200
) -> dict[str, float]:
    """Mean log predictive density per observation (nats), per direction fitted and present.

    A fitted mixture scores with its posterior predictive (``n_draws`` draws); the KDE
    route with its interpolated KDE. Rows outside a model's domain raise.
    """
    out = {}
    fitted_dirs = model.fits if isinstance(model, FittedModel) else model.kdes
    for d in DIRECTIONS:
        sub = calibration.where_direction(d)
        if len(sub) == 0 or d not in fitted_dirs:
            continue
        if isinstance(model, FittedModel):
            lp = model.predictive_log_prob(d, sub.prominence_n, sub.depth_mm,
                                           sub.stiffness_nm_per_rad, n_draws=n_draws)
        else:
            lp = model.log_prob(d, sub.prominence_n, sub.depth_mm, sub.stiffness_nm_per_rad)
        out[d] = float(np.mean(lp))
    return out
