"""The error shared by repeated sweeps of one site: a site effect marginalised on a grid.

Repeated longitudinal sweeps of one nodule re-measure the same line: the uneven surface
over the nodule, the local layer and the nodule's seat put every repeat's prominence off
by the same factor. Measured in the simulator through the signal pipeline
(``benchmarks/site_variance.py``, docs/evaluation.md): 91-96 % of the longitudinal
prominence variance is between sites, at every stiffness, and a site's deviation at one
stiffness is the same factor at every other (correlation 0.91-0.99 between 0.65 and
0.94 Nm/rad). The calibrated density p_K(F | cell) is the *marginal* over sites; the belief
that multiplies it over repeats counts one site's error once per repeat.

The model (docs/equations.md, "Site effect"), for each cell (depth or no nodule) and
stiffness K::

    log F = mu_K(cell) + sigma_cell z + omega_K(cell) e,   z, e ~ N(0, 1),

z shared by every longitudinal sweep of a session (the site), e new at every sweep:
p_K(F | cell, z) is log-normal with log-location mu + sigma z and log-scale omega (the
within-site density). sigma and omega are the site fit's (``models.site``: NumPyro on a
sites x repeats campaign); mu is set so that the mean of F over sites and sweeps,
exp(mu + (sigma^2 + omega^2) / 2), is the calibrated table's mean E_K[F | cell], so the
model follows the calibrated depth curve between the fitted depths. ``z`` lives on a
fixed grid of ``n_site`` nodes with normal prior weights; the belief carries P(z | cell)
per cell next to P(d) (:mod:`jaxpalp.belief`), so Eq. 3 on the joint (cell, z) is exact on
the grid, and P(N), P(d) and the stiffness rules see the marginals.

Why log-normal rather than the calibrated mixture shrunk: the calibrated mixtures carry
the between-site spread in the spacing of their components, not in their widths (on the
shipped model 71 % of the components are narrower than the site factor alone), so no
per-component deconvolution recovers a within-site density from them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int

from .families._base import normal_log_pdf
from .sensor import MixtureTable

#: Default number of site-effect nodes and their half-width (standard deviations).
N_SITE_NODES = 41
SITE_NODE_RANGE = 4.0
class SiteEffect(NamedTuple):
    """The site effect of one sweep direction on the controller's grid.

    Attributes:
        within: the within-site table p_K(F | cell, z = 0) (log-normal, one component),
            (n_stiffness, n_depth + 1, 1).
        sigma: sd of the log site factor per cell, (n_depth + 1,), last: no nodule.
        nodes: standard-normal nodes z_j of the site effect, (n_site,).
        log_prior: log prior weights of the nodes (normal, normalised), (n_site,).
    """

    within: MixtureTable
    sigma: Float[Array, " n_cell"]
    nodes: Float[Array, " n_site"]
    log_prior: Float[Array, " n_site"]

    @property
    def n_site(self) -> int:
        return int(self.nodes.shape[0])


def site_nodes(n: int = N_SITE_NODES, half_width: float = SITE_NODE_RANGE):
    """Evenly spaced nodes on [-half_width, half_width] and their normalised log N(0, 1)
    weights (the trapezoid rule of the standard normal)."""
    if int(n) < 3 or int(n) % 2 == 0:
        raise ValueError(f"n_site: expected an odd integer >= 3, got {n!r}")
    if not (np.isfinite(half_width) and half_width > 0):
        raise ValueError(f"half_width: expected a finite value > 0, got {half_width!r}")
    z = np.linspace(-half_width, half_width, int(n))
    lw = -0.5 * z**2
    lw = lw - np.log(np.sum(np.exp(lw)))
    return z, lw


def within_table(marginal: MixtureTable, sigma, omega) -> MixtureTable:
    """The within-site table at z = 0 (module docstring): log-normal, log-scale omega, and
    the log-location that gives the calibrated mean once mixed over sites and sweeps.

    Args:
        marginal: the calibrated (marginal over sites) table; only its means are used.
        sigma: sd of the log site factor per cell, (n_depth + 1,), >= 0.
        omega: within-site sd of log F, (n_stiffness, n_depth + 1), > 0.

    Returns:
        A one-component log-normal ``MixtureTable`` of the marginal's leading shape.

    Raises:
        ValueError: naming the argument, for a wrong shape or a value out of range.
    """
    n_cell = marginal.n_depth + 1
    s = np.asarray(sigma, np.float64)
    om = np.asarray(omega, np.float64)
    if s.shape != (n_cell,):
        raise ValueError(f"sigma: expected shape ({n_cell},) (one per cell), got {s.shape}")
    if not np.all(np.isfinite(s) & (s >= 0)):
        raise ValueError("sigma: expected finite values >= 0")
    if om.shape != (marginal.n_stiffness, n_cell):
        raise ValueError(
            f"omega: expected shape {(marginal.n_stiffness, n_cell)} (stiffness, cell), "
            f"got {om.shape}"
        )
    if not np.all(np.isfinite(om) & (om > 0)):
        raise ValueError("omega: expected finite values > 0")
    mean = np.maximum(np.asarray(marginal.mean(), np.float64), 1e-9)
    loc = np.log(mean) - 0.5 * (s[None, :] ** 2 + om**2)
    ones = np.ones_like(loc)[..., None]
    return MixtureTable(ones, loc[..., None], om[..., None], family="lognormal")


def site_effect(marginal: MixtureTable, sigma, omega, n_site: int = N_SITE_NODES) -> SiteEffect:
    """The :class:`SiteEffect` of a calibrated table, per-cell sigma and per-(stiffness,
    cell) omega (see :func:`within_table`, :func:`site_nodes`)."""
    z, lw = site_nodes(n_site)
    dtype = marginal.means.dtype
    return SiteEffect(
        within=within_table(marginal, sigma, omega),
        sigma=jnp.asarray(np.asarray(sigma, np.float64), dtype),
        nodes=jnp.asarray(z, dtype),
        log_prior=jnp.asarray(lw, dtype),
    )


def log_lik(
    site: SiteEffect, f: Float[Array, ""], stiffness_index: Int[Array, ""]
) -> Float[Array, "n_cell n_site"]:
    """log p_K(F | cell, z_j) = log p_K^w(F e^{-s} | cell) - s, s = sigma_cell z_j."""
    s = site.sigma[:, None] * site.nodes[None, :]  # (n_cell, n_site)
    f = jnp.asarray(f, s.dtype)
    table = site.within
    loc = table.means[stiffness_index][:, None, :]
    scale = table.scales[stiffness_index][:, None, :]
    if table.component_family.name == "lognormal":
        # log(F e^{-s}) = log F - s: the node shifts the working variable (one log per
        # sweep instead of an exp and a log per cell and node); the Jacobian is -(log F - s)
        pos = f > 0
        y = (jnp.log(jnp.where(pos, f, 1.0)) - s)[..., None]
        lp = jnp.where(pos, normal_log_pdf(y, loc, scale) - y, -jnp.inf)
    else:
        lp = table.component_family.log_prob((f * jnp.exp(-s))[..., None], loc, scale)
    w = jnp.log(table.weights[stiffness_index])[:, None, :]
    if table.weights.shape[-1] == 1:  # one component: the sum is its own term
        return (w + lp)[..., 0] - s
    return logsumexp(w + lp, axis=-1) - s


def marginal_log_lik(site: SiteEffect, f, stiffness_index) -> Float[Array, " n_cell"]:
    """log p_K(F | cell) with the site effect integrated over its prior: the one-sweep
    likelihood the site model implies (close to the calibrated marginal's)."""
    return logsumexp(log_lik(site, f, stiffness_index) + site.log_prior[None, :], axis=-1)


def on_grid(depths_mm, at_depths_mm, values, value_none) -> np.ndarray:
    """Per-cell values on a depth grid from values at calibrated depths (sigma, or omega at
    one stiffness): log-linear in depth between them, constant beyond; the no-nodule value
    last.

    Args:
        depths_mm: the grid's depths (mm).
        at_depths_mm: the calibrated depths (mm), increasing.
        values: the values there, finite and > 0.
        value_none: the no-nodule value, finite and > 0.

    Raises:
        ValueError: naming the argument, if no depth is given or a value is not > 0.
    """
    d = np.asarray(at_depths_mm, float)
    v = np.asarray(values, float)
    if d.size == 0 or d.shape != v.shape or np.any(np.diff(d) <= 0):
        raise ValueError(
            f"at_depths_mm: expected increasing depths, one per value, got {d.tolist()}"
        )
    for name, x in (("values", v), ("value_none", np.asarray([value_none], float))):
        if not np.all(np.isfinite(x) & (x > 0)):
            raise ValueError(f"{name}: expected finite values > 0, got {x.tolist()}")
    out = np.exp(np.interp(np.asarray(depths_mm, float), d, np.log(v)))
    return np.append(out, float(value_none))
