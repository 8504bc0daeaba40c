"""The peak-width likelihood of longitudinal sweeps, on the joint (cell, site effect) grid.

A longitudinal sweep measures more than its prominence F: the width W of its force peak
(:func:`jaxpalp.signal.width.peak_width`) widens with depth. What a line's uneven surface
does to F it does to W too: measured through the signal pipeline on fresh sites, the line's
deviation of log W from its depth's mean is 0.9 correlated with its deviation of log F, and
nearly all of it is shared by the line's sweeps (docs/evaluation.md, "The peak's width").
So W tells depth through the combination in which the site's error cancels. The model
(docs/equations.md, "Peak width"), per cell (depth) and stiffness K::

    log W = m_K(cell) + b_K(cell) z + u + omega_K e,   u ~ N(0, tau^2), e ~ N(0, 1),

with z the site factor of :mod:`jaxpalp.site` (the node of the belief's P(z | cell)),
b = gamma_cell s_cell the width's share of it (s_cell the factor's sd in log F, gamma_cell
the fitted share at the cell's depth: ``models.width.WidthFit.width_effect``), u the line's
own residual shared by every longitudinal sweep of the session (with the model's own
uncertainty of m, which the session's sweeps share too: tau per cell) and e new at every
sweep. u is Gaussian, so it is
integrated exactly: given (cell, z_j) the widths' residuals r_i = log W_i - m - b z_j are
a Gaussian sequence whose predictive after n sweeps is

    r_{n+1} | r_1..r_n ~ N(S / L, 1 / L + omega^2),   L = 1 / tau^2 + sum_i 1 / omega_i^2,
                                                       S = sum_i r_i / omega_i^2,

and the belief carries S per (cell, node) and L per cell (``Belief.width_sum``,
``Belief.width_precision``). The width is a depth measurement: its likelihood under "no
nodule" is its predictive under "nodule" (the belief's own mixture over cells and nodes),
so a width does not by itself move P(N).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax.scipy.special import logsumexp
from jaxtyping import Array, Float, Int

_LOG_2PI = 1.8378770664093453


class WidthEffect(NamedTuple):
    """The peak-width likelihood on the controller's grid (module docstring).

    Attributes:
        loc: m_K(cell), the mean log width (log mm), (n_stiffness, n_depth + 1); the
            no-nodule entry is not used.
        slope: b_K(cell), the log width's shift per unit of the site node z,
            (n_stiffness, n_depth + 1).
        within_sd: omega_K, the within-line sd of log W, (n_stiffness,).
        line_sd: tau, the sd of the line's shared residual u per cell, (n_depth + 1,)
            (``models.width.WidthFit.line_sd_on``; a scalar is taken for every cell).
    """

    loc: Float[Array, "n_stiffness n_cell"]
    slope: Float[Array, "n_stiffness n_cell"]
    within_sd: Float[Array, " n_stiffness"]
    line_sd: Float[Array, " n_cell"]


def init_stats(width: WidthEffect, n_cell: int, n_site: int, dtype):
    """(S, L) before any width: zeros of shape (n_cell, n_site) and 1 / tau^2 per cell."""
    tau = jnp.broadcast_to(jnp.asarray(width.line_sd, dtype), (n_cell,))
    return jnp.zeros((n_cell, n_site), dtype), 1.0 / (tau * tau)


def log_lik(
    width: WidthEffect, width_sum: Float[Array, "n_cell n_site"],
    width_precision: Float[Array, " n_cell"], w_mm: Float[Array, ""],
    stiffness_index: Int[Array, ""], nodes: Float[Array, " n_site"],
) -> tuple[Float[Array, "n_cell n_site"], Float[Array, "n_cell n_site"]]:
    """log p(W | cell, z_j, the session's earlier widths) and the residual r / omega^2 that
    :func:`update_stats` adds, every cell and node (the no-nodule row is the caller's:
    see :func:`no_nodule_row`).

    Args:
        width: the width model.
        width_sum, width_precision: S and L of the earlier widths (module docstring).
        w_mm: the sweep's peak width (mm).
        stiffness_index: the sweep's stiffness index.
        nodes: the site nodes z_j (``jaxpalp.site.SiteEffect.nodes``).
    """
    k = stiffness_index
    dtype = width_sum.dtype
    y = jnp.log(jnp.asarray(w_mm, dtype))
    r = y - width.loc[k][:, None] - width.slope[k][:, None] * nodes[None, :]
    om2 = jnp.asarray(width.within_sd[k], dtype) ** 2
    lam = width_precision[:, None]
    var = 1.0 / lam + om2
    d = r - width_sum / lam
    lp = -0.5 * (d * d / var + jnp.log(var) + _LOG_2PI) - y  # density of W, not of log W
    return lp, r / om2


def no_nodule_row(lp: Float[Array, "n_cell n_site"], log_p_depth: Float[Array, " n_depth"],
                  log_p_site: Float[Array, "n_cell n_site"]) -> Float[Array, "n_cell n_site"]:
    """``lp`` with its no-nodule row replaced by the width's predictive under "nodule",
    log sum_{d, j} P(d) P(z_j | d) p(W | d, z_j): the width leaves P(N) as it was."""
    pred = logsumexp(log_p_depth[:, None] + log_p_site[:-1] + lp[:-1])
    return jnp.where(_last_row(lp), pred, lp)


def _last_row(a: Float[Array, "n_cell n_site"]):
    """True on the no-nodule row of a (cell, node) array, a broadcastable mask: a select,
    which the backend fuses with the elementwise work around it (a scatter into the row
    made the CPU compute the whole fused likelihood element by element: 4x slower)."""
    return (jnp.arange(a.shape[0]) == a.shape[0] - 1)[:, None]


def update_stats(width: WidthEffect, width_sum, width_precision, scaled_residual,
                 stiffness_index, use):
    """(S, L) after one more width where ``use`` (a valid longitudinal sweep with a
    finite width), else as they were; the no-nodule row's S stays 0 (its residual is
    not a width's under a nodule)."""
    add = jnp.asarray(width.within_sd[stiffness_index], width_sum.dtype) ** -2
    scaled_residual = jnp.where(_last_row(scaled_residual), 0.0, scaled_residual)
    return (jnp.where(use, width_sum + scaled_residual, width_sum),
            jnp.where(use, width_precision + add, width_precision))
