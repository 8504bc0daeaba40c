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
per (condition, stiffness), the stiffness levels, and provenance.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import jax.numpy as jnp
import numpy as np
import numpyro
import numpyro.distributions as dist

from jaxpalp.io import check_schema
from jaxpalp.jsonio import read_json
from jaxpalp.sensor import MixtureTable
from jaxpalp.site import N_SITE_NODES, SiteEffect, on_grid, site_effect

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
    """

    depths_mm: np.ndarray
    stiffnesses: np.ndarray
    sigma: np.ndarray
    sigma_sd: np.ndarray
    omega: np.ndarray
    direction: str = "longitudinal"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        n_c = np.asarray(self.depths_mm).shape[0]
        for name in ("sigma", "sigma_sd"):
            v = np.asarray(getattr(self, name), float)
            if v.shape != (n_c,) or not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(
                    f"SiteFit.{name}: expected {n_c} finite values >= 0 (one per condition)"
                )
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
        return site_effect(marginal, self.sigma_on(depths_mm),
                           self.omega_on(depths_mm, stiffnesses), n_site)


def save_site_fit(fit: SiteFit, path: str | os.PathLike) -> None:
    """Write a :class:`SiteFit` as JSON (schema ``jaxpalp.site_effect`` v1)."""
    d = np.asarray(fit.depths_mm, float)
    doc = {
        "schema": SCHEMA, "schema_version": SCHEMA_VERSION, "direction": fit.direction,
        "depths_mm": [None if not np.isfinite(v) else float(v) for v in d],
        "stiffnesses_nm_per_rad": [float(v) for v in fit.stiffnesses],
        "sigma": [float(v) for v in fit.sigma], "sigma_sd": [float(v) for v in fit.sigma_sd],
        "omega": np.asarray(fit.omega, float).tolist(), "meta": fit.meta,
    }
    with open(path, "w") as fh:
        json.dump(doc, fh, indent=1)
        fh.write("\n")


def load_site_fit(path: str | os.PathLike) -> SiteFit:
    """Read a :func:`save_site_fit` file.

    Raises:
        ValueError: naming the field, for a file that is not JSON, of another schema or
            version, or with a missing / malformed field.
    """
    doc = read_json(path)
    check_schema(doc, SCHEMA, SCHEMA_VERSION, str(path))
    try:
        depths = np.asarray([np.nan if v is None else float(v) for v in doc["depths_mm"]])
        return SiteFit(
            depths_mm=depths,
            stiffnesses=np.asarray(doc["stiffnesses_nm_per_rad"], float),
            sigma=np.asarray(doc["sigma"], float),
            sigma_sd=np.asarray(doc["sigma_sd"], float),
            omega=np.asarray(doc["omega"], float),
            direction=str(doc.get("direction", "longitudinal")),
            meta=dict(doc.get("meta", {})),
        )
    except KeyError as e:
        raise ValueError(f"{path}: missing field {e.args[0]!r}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: {e}") from None
