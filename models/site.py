"""The site-level term of the longitudinal likelihood (the error shared by repeated
sweeps of one site), as a NumPyro random-effects model, and its file.

Data: a sites x repeats campaign, prominences F[i, k, r] of site i (one nodule condition,
one sweep line), stiffness k, repeat r. The model, on log F (the site factor is
multiplicative: a site's deviation is the same fraction at every stiffness)::

    z_i ~ N(0, 1)                                       one per site, shared by its sweeps
    log F[i, k, r] ~ N(m[c, k] + sigma_c z_i, omega[c, k])   c = the site's condition

with a free mean m and within-site sd omega per (condition, stiffness) and a between-site
sd sigma per condition (weakly informative log-normal priors). NUTS on the non-centred
parametrisation (``fitting.site.fit_site_effect``). sigma_c is the ``sigma`` of
:mod:`jaxpalp.site` at the condition's depth; ``site_effect`` puts it on a controller grid.

File: JSON, schema ``jaxpalp.site_effect`` v1 (docs/formats.md): the conditions' depths
(null: no nodule), the posterior mean and sd of sigma per condition, the within-site sd
per (condition, stiffness), the stiffness levels, and provenance. The same document sits
in a likelihood model's ``fit_info["site_effect"]`` (:func:`with_site_fit`,
:func:`site_fit_of`): the site effect of the model's own campaign (``jaxpalp fit`` on a
``sites:S,R`` campaign) or the one a transfer carried from its source.

A few labelled sweeps of a new tissue share sites too: a few-shot plan sweeps each
condition along one line, so its sweeps carry that line's error in common.
:func:`grouped_log_lik` is the likelihood of such rows with one site factor per line,
marginalised on the nodes of :mod:`jaxpalp.site`: each line's rows are scaled by a
common e^{sigma z_j} and the node weights integrate z out, so that the transfer's
tissue parameters do not take a line's bias for the tissue's (the hierarchical and
covariate models use it where the source has a site effect). The per-row density there
is the calibrated marginal (it already holds the between-site spread once), so a line's
mean is given the spread sigma^2 (1 + 1/n) + omega^2 / n rather than sigma^2 +
omega^2 / n: a little wider than the site model's, never narrower.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import jax
import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist
from jax.scipy.special import logsumexp

from jaxpalp.jsonio import read_json
from jaxpalp.sensor import MixtureTable
from jaxpalp.site import N_SITE_NODES, SiteEffect, on_grid, site_effect, site_nodes

from .fit_info import block_of, read_document, with_block

SCHEMA = "jaxpalp.site_effect"
SCHEMA_VERSION = 1
#: Prior medians of the between- and within-site sd of log F (a few per cent).
SIGMA_PRIOR_MEDIAN = 0.05
OMEGA_PRIOR_MEDIAN = 0.03


def site_model(log_f, valid, condition_of_site, *, n_conditions: int, n_stiffness: int):
    """NumPyro model of log prominences of a sites x repeats design (module docstring).

    Args:
        log_f: log F, shape (n_sites, n_stiffness, n_repeats); any value where not valid.
        valid: 1.0 where the sweep gave a positive finite prominence, else 0.0.
        condition_of_site: condition index of each site, (n_sites,) int.
        n_conditions, n_stiffness: sizes (static).
    """
    n_sites = log_f.shape[0]
    cells = (n_conditions, n_stiffness)
    m = numpyro.sample("m", dist.Normal(jnp.zeros(cells) - 2.0, 3.0).to_event(2))
    sigma = numpyro.sample(
        "sigma", dist.LogNormal(jnp.full((n_conditions,), np.log(SIGMA_PRIOR_MEDIAN)),
                                1.5).to_event(1))
    omega = numpyro.sample(
        "omega", dist.LogNormal(jnp.full(cells, np.log(OMEGA_PRIOR_MEDIAN)), 1.5).to_event(2))
    with numpyro.plate("site", n_sites):
        z = numpyro.sample("z", dist.Normal(0.0, 1.0))
    c = condition_of_site
    loc = m[c] + (sigma[c] * z)[:, None]  # (site, stiffness)
    lp = dist.Normal(loc[..., None], omega[c][..., None]).log_prob(log_f)
    numpyro.factor("log_f", jnp.sum(jnp.where(valid > 0, lp, 0.0)))


@dataclass(frozen=True)
class SiteFit:
    """A fitted site effect of one sweep direction (module docstring).

    Attributes:
        depths_mm: depth of each condition (mm), NaN for no nodule, (n_conditions,).
        stiffnesses: the campaign's stiffness levels (Nm/rad), (n_stiffness,).
        sigma: posterior mean of the between-site sd of log F per condition.
        sigma_sd: its posterior sd.
        omega: posterior mean of the within-site sd per (condition, stiffness).
        direction: the sweep direction ("longitudinal").
        meta: provenance (design, sampler settings and diagnostics).
        curve_var: per condition, the variance of log F's mean curve that the model's
            posterior leaves (a fit's from its campaign, a transfer's from its few
            sweeps), shared by a session's sweeps as the line's factor is, or None (0).
            The belief's site factor has sd sqrt(sigma^2 + curve_var)
            (:meth:`shared_sigma_on`), and the peak width's share of it is scaled by
            that sd (``models.width.WidthFit.width_effect``).
    """

    depths_mm: np.ndarray
    stiffnesses: np.ndarray
    sigma: np.ndarray
    sigma_sd: np.ndarray
    omega: np.ndarray
    direction: str = "longitudinal"
    meta: dict = field(default_factory=dict)
    curve_var: np.ndarray | None = None

    def __post_init__(self):
        n_c = np.asarray(self.depths_mm).shape[0]
        for name in ("sigma", "sigma_sd"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (n_c,) or not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(
                    f"SiteFit.{name}: expected {n_c} finite values >= 0 (one per condition)"
                )
        if self.curve_var is not None:
            v = np.asarray(self.curve_var, float)
            if v.shape != (n_c,) or not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(f"SiteFit.curve_var: expected {n_c} finite values >= 0 (one "
                                 "per condition) or None")
        om = np.asarray(self.omega, float)
        if om.shape != (n_c, np.asarray(self.stiffnesses).shape[0]):
            raise ValueError(
                f"SiteFit.omega: expected shape (n_conditions, n_stiffness), got {om.shape}"
            )
        if not np.any(np.isnan(np.asarray(self.depths_mm, float))):
            raise ValueError("SiteFit.depths_mm: expected a no-nodule condition (NaN depth)")
        if not np.any(np.isfinite(np.asarray(self.depths_mm, float))):
            raise ValueError("SiteFit.depths_mm: expected at least one nodule depth")

    def _on(self, depths_mm, values) -> np.ndarray:
        d = np.asarray(self.depths_mm, float)
        nod = np.isfinite(d)
        order = np.argsort(d[nod])
        v = np.asarray(values, float)
        return on_grid(depths_mm, d[nod][order], v[nod][order], float(v[~nod][0]))

    def sigma_on(self, depths_mm) -> np.ndarray:
        """sigma per cell of a depth grid, the no-nodule value last (log-linear in depth
        between the conditions, :func:`jaxpalp.site.on_grid`)."""
        return self._on(depths_mm, self.sigma)

    def shared_sigma_on(self, depths_mm) -> np.ndarray:
        """The sd of the belief's shared factor of log F, sqrt(sigma^2 + curve_var), per
        cell of a depth grid (as :meth:`sigma_on`)."""
        v = 0.0 if self.curve_var is None else np.asarray(self.curve_var, float)
        return self._on(depths_mm, np.sqrt(np.asarray(self.sigma, float) ** 2 + v))

    def omega_on(self, depths_mm, stiffnesses) -> np.ndarray:
        """omega per (stiffness, cell) of a grid: log-linear in depth as sigma, linear in
        stiffness between the fitted levels (constant beyond), shape (n_K, n_depth + 1)."""
        per_k = np.stack([self._on(depths_mm, self.omega[:, j])
                          for j in range(len(self.stiffnesses))], 1)  # (cell, fitted K)
        ks = np.asarray(self.stiffnesses, float)
        order = np.argsort(ks)
        out = [np.interp(np.asarray(stiffnesses, float), ks[order], row[order]) for row in per_k]
        return np.stack(out, 1)

    def site_effect(self, marginal: MixtureTable, depths_mm, stiffnesses,
                    n_site: int = N_SITE_NODES) -> SiteEffect:
        """The controller's :class:`jaxpalp.site.SiteEffect` for a calibrated table on a
        grid of ``depths_mm`` x ``stiffnesses``."""
        return site_effect(marginal, self.shared_sigma_on(depths_mm),
                           self.omega_on(depths_mm, stiffnesses), n_site)


def site_fit_to_dict(fit: SiteFit) -> dict:
    """The JSON document of a :class:`SiteFit` (schema ``jaxpalp.site_effect`` v1)."""
    d = np.asarray(fit.depths_mm, float)
    return {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "direction": fit.direction,
        "depths_mm": [None if not np.isfinite(v) else float(v) for v in d],
        "stiffnesses_nm_per_rad": [float(v) for v in fit.stiffnesses],
        "sigma": [float(v) for v in fit.sigma], "sigma_sd": [float(v) for v in fit.sigma_sd],
        "omega": np.asarray(fit.omega, float).tolist(), "meta": fit.meta,
        **({} if fit.curve_var is None else {"curve_var": [float(v) for v in fit.curve_var]}),
    }


def site_fit_from_dict(doc, where: str = "site effect") -> SiteFit:
    """The :class:`SiteFit` of a :func:`site_fit_to_dict` document.

    Raises:
        ValueError: naming ``where`` and the field, for another schema or version or a
            missing / malformed field.
    """
    def build(doc):
        depths = np.asarray([np.nan if v is None else float(v) for v in doc["depths_mm"]])
        return SiteFit(
            depths_mm=depths,
            stiffnesses=np.asarray(doc["stiffnesses_nm_per_rad"], float),
            sigma=np.asarray(doc["sigma"], float),
            sigma_sd=np.asarray(doc["sigma_sd"], float),
            omega=np.asarray(doc["omega"], float),
            direction=str(doc.get("direction", "longitudinal")),
            meta=dict(doc.get("meta", {})),
            curve_var=(None if doc.get("curve_var") is None
                       else np.asarray(doc["curve_var"], float)),
        )

    return read_document(doc, SCHEMA, SCHEMA_VERSION, where, build)


def save_site_fit(fit: SiteFit, path: str | os.PathLike) -> None:
    """Write a :class:`SiteFit` as JSON (schema ``jaxpalp.site_effect`` v1)."""
    doc = site_fit_to_dict(fit)
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")


def load_site_fit(path: str | os.PathLike) -> SiteFit:
    """Read a :func:`save_site_fit` file.

    Raises:
        ValueError: naming the field, for a file that is not JSON, of another schema or
            version, or with a missing / malformed field.
    """
    return site_fit_from_dict(read_json(path), str(path))


#: Where a likelihood model keeps its site effect (``fit_info``).
FIT_INFO_KEY = "site_effect"


def site_fit_of(model, where: str = "model") -> SiteFit | None:
    """The site effect a likelihood model (``models.FittedModel``) carries in its
    ``fit_info``, or None.

    Raises:
        ValueError: a malformed site-effect block (named ``where.fit_info.site_effect``).
    """
    return block_of(model, FIT_INFO_KEY, site_fit_from_dict, where)


def with_site_fit(model, fit: SiteFit | None, how: str = ""):
    """The model with ``fit`` as its site effect (``fit_info["site_effect"]``; None: none),
    ``how`` recorded in the block's ``meta.provenance`` (e.g. "fitted on the campaign's
    repeats", "carried from the source model")."""
    return with_block(model, FIT_INFO_KEY, None if fit is None else site_fit_to_dict(fit), how)


def row_sigma(fit: SiteFit | None, direction, depth_mm) -> np.ndarray:
    """sigma of each calibration row's site factor: the fit's at the row's depth
    (log-linear between its conditions, :func:`jaxpalp.site.on_grid`; the no-nodule value
    for NaN) for the fit's direction, 0 for the other direction or without a fit."""
    d = np.asarray(depth_mm, float)
    out = np.zeros(d.shape)
    if fit is None:
        return out
    on = np.asarray(direction).astype(str) == fit.direction
    if np.any(on & np.isfinite(d)):
        sel = on & np.isfinite(d)
        out[sel] = fit.sigma_on(d[sel])[:-1]
    out[on & ~np.isfinite(d)] = fit.sigma_on(np.zeros(0))[-1]
    return out


#: Nodes of the line factor in :func:`grouped_log_lik` (odd; on +-4 sd).
GROUP_NODES = 21


def grouped_log_lik(dist_rows, f, weight, group, sigma, n_nodes: int = GROUP_NODES):
    """Sum over rows of log p(F), each line's rows sharing one site factor (module
    docstring), integrated on ``n_nodes`` nodes of N(0, 1).

    Args:
        dist_rows: the rows' marginal density (a NumPyro distribution of batch shape (n,)).
        f: prominences F (N), (n,).
        weight: 1 for a real row, 0 for padding, (n,).
        group: each row's line in [0, n), (n,) int (a row of its own: its own group).
        sigma: sd of the log site factor of each row, (n,) (0: no shared factor).
        n_nodes: nodes of the factor (static).

    Returns:
        The log likelihood (scalar): sum over groups of logsumexp_j (log w_j + sum of the
        group's weighted log p(F e^{-sigma z_j}) - sigma z_j).
    """
    z, lw = site_nodes(int(n_nodes))
    z = jnp.asarray(z, f.dtype)
    lw = jnp.asarray(lw, f.dtype)
    s = sigma[None, :] * z[:, None]  # (node, row)
    lp = dist_rows.log_prob(f[None, :] * jnp.exp(-s)) - s  # (node, row)
    lp = jnp.where(weight[None, :] > 0, lp, 0.0) * weight[None, :]
    n = f.shape[0]
    per_group = jax.vmap(lambda row: jax.ops.segment_sum(row, group, num_segments=n))(lp)
    return jnp.sum(logsumexp(lw[:, None] + per_group, axis=0))
