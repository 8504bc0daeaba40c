"""The error shared by repeated sweeps of one site: a site effect marginalised on a grid.

Repeated longitudinal sweeps of one nodule re-measure the same line: the uneven surface
over the nodule, the local layer and the nodule's seat put every repeat's prominence off
by the same factor. Measured in the simulator through the signal pipeline
(``benchmarks/site_variance.py``, docs/evaluation.md): 91-96 % of the longitudinal
prominence variance is between sites, at every stiffness, and a site's deviation at one
stiffness is the same factor at every other (correlation 0.91-0.99 between 0.65 and
0.94 Nm/rad). The calibrated density p_K(F | cell) is the *marginal* over sites; the belief
that multiplies it over repeats counts one site's error once per repeat.

The model (docs/equations.md, "Site effect")::

    F = exp(sigma_cell z) G,   z ~ N(0, 1) shared by every longitudinal sweep of a session,
    G ~ p_K^w(F | cell)        the within-site density (sweep-to-sweep part),

so p_K(F | cell, z) = exp(-s) p_K^w(F exp(-s) | cell) with s = sigma_cell z (an exact change
of variables for every family), and marginalising z gives back the calibrated density.
``z`` lives on a fixed grid of ``n_site`` nodes with normal prior weights; the belief carries
P(z | cell) per cell next to P(d) (:mod:`jaxpalp.belief`), so Eq. 3 on the joint (cell, z) is
exact on the grid, and P(N), P(d) and the stiffness rules see the marginals.

:func:`within_table` derives p^w from the marginal table and sigma by matching each
component's first two moments (exact in log space for lognormal components; for
(truncated) normal components the moments of the untruncated normal are matched, accurate
where the site factor's sd is a few per cent, as measured).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int

from .sensor import MixtureTable

#: Default number of site-effect nodes and their half-width (standard deviations).
N_SITE_NODES = 41
SITE_NODE_RANGE = 4.0
#: Least within-site scale, as a fraction of the marginal component's scale.
WITHIN_SCALE_FLOOR = 0.1


class SiteEffect(NamedTuple):
    """The site effect of one sweep direction on the controller's grid.

    Attributes:
        within: the within-site table p_K^w(F | cell), the marginal's shape.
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


def within_table(marginal: MixtureTable, sigma) -> MixtureTable:
    """The within-site table whose mixture over the site factor has the marginal's
    component moments (module docstring).

    Args:
        marginal: the calibrated (marginal over sites) table.
        sigma: sd of the log site factor per cell, (n_depth + 1,), >= 0.

    Returns:
        A ``MixtureTable`` of the marginal's shape and family.

    Raises:
        ValueError: if ``sigma`` has the wrong shape or is negative / not finite.
    """
    s = np.asarray(sigma, np.float64)
    if s.shape != (marginal.n_depth + 1,):
        raise ValueError(
            f"sigma: expected shape ({marginal.n_depth + 1},) (one per cell), got {s.shape}"
        )
    if not np.all(np.isfinite(s) & (s >= 0)):
        raise ValueError("sigma: expected finite values >= 0")
    mu = np.asarray(marginal.means, np.float64)
    tau = np.asarray(marginal.scales, np.float64)
    s2 = (s**2)[None, :, None]
    if marginal.family == "lognormal":  # log F = log G + s: shift-free, variances add
        loc_w = mu
        var_w = tau**2 - s2
    else:  # E[G e^s] = E[G] e^{s2/2}, E[(G e^s)^2] = E[G^2] e^{2 s2}
        loc_w = mu * np.exp(-s2 / 2)
        var_w = (tau**2 + mu**2) * np.exp(-2 * s2) - loc_w**2
    scale_w = np.sqrt(np.maximum(var_w, (WITHIN_SCALE_FLOOR * tau) ** 2))
    return MixtureTable(np.asarray(marginal.weights), loc_w, scale_w, family=marginal.family)


def site_effect(marginal: MixtureTable, sigma, n_site: int = N_SITE_NODES) -> SiteEffect:
    """The :class:`SiteEffect` of a marginal table and per-cell sigma (see
    :func:`within_table`, :func:`site_nodes`)."""
    z, lw = site_nodes(n_site)
    dtype = marginal.means.dtype
    return SiteEffect(
        within=within_table(marginal, sigma),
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
    scaled = (f * jnp.exp(-s))[..., None]  # (n_cell, n_site, 1)
    table = site.within
    lp = table.component_family.log_prob(
        scaled, table.means[stiffness_index][:, None, :],
        table.scales[stiffness_index][:, None, :],
    )
    w = jnp.log(table.weights[stiffness_index])[:, None, :]
    return logsumexp(w + lp, axis=-1) - s


def marginal_log_lik(site: SiteEffect, f, stiffness_index) -> Float[Array, " n_cell"]:
    """log p_K(F | cell) with the site effect integrated over its prior: the one-sweep
    likelihood the site model implies (close to the calibrated marginal's)."""
    return logsumexp(log_lik(site, f, stiffness_index) + site.log_prior[None, :], axis=-1)


def sigma_on_grid(depths_mm, sigma_at_mm: dict[float, float], sigma_none: float) -> np.ndarray:
    """Per-cell sigma on a depth grid from values at calibrated depths: log sigma linear
    in depth between them, constant beyond; the no-nodule value last.

    Raises:
        ValueError: if no depth is given or a sigma is not finite and > 0.
    """
    if not sigma_at_mm:
        raise ValueError("sigma_at_mm: expected at least one (depth, sigma) pair")
    d = np.asarray(sorted(sigma_at_mm), float)
    s = np.asarray([sigma_at_mm[k] for k in sorted(sigma_at_mm)], float)
    for name, v in (("sigma_at_mm", s), ("sigma_none", np.asarray([sigma_none], float))):
        if not np.all(np.isfinite(v) & (v > 0)):
            raise ValueError(f"{name}: expected finite values > 0, got {v.tolist()}")
    out = np.exp(np.interp(np.asarray(depths_mm, float), d, np.log(s)))
    return np.append(out, float(sigma_none))
