"""The survey's likelihood: what one sweep line says about a candidate nodule centre at
offset u from it, p_K(F, delta | d, u), and about no nodule there.

A survey cell takes from a sweep the window observation of
:func:`jaxpalp.signal.peaks.window_observation`: F (N), the highest force above the ALS
baseline within +-w of the cell's position along the line, and delta (mm), where in the
window it lies. Under "a nodule of depth d is centred in the cell", with the line at
offset u from it (u = the line's fixed coordinate minus the cell's: x for a lateral
sweep, y for a longitudinal one, whose response is symmetric so |u| is used):

    z = log(F + eps) ~ (1 - o) N(mu_K(d, u), s_K(d, u)) + o N(mu_K(d, u), 3 s_K(d, u))
    delta ~ pi(d, u) N(b, s_delta) + (1 - pi(d, u)) U(-w, w)

(the peak lies at the cell where it is located at all). Under "no nodule in the cell"
the window holds the background or, with probability ``q_near``, the flank of a nodule
beside the cell:

    z ~ (1 - q) [background N(mu_K^0, s_K^0)] + q [near N(mu_K^near, s_K^near)]
    delta ~ U(-w, w)

Both with the same outlier weight o. The parameters are tables on calibrated depths,
stiffness levels and offsets (``models.offset`` fits them from an offset campaign,
:mod:`jaxpalp.sim.offset_campaign`); here they are arrays on the survey's depth grid,
linear in u between the offsets of ``offsets_mm``; outside a direction's reach
(``reach_mm``) a sweep says nothing about a cell.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float, Int

_LOG_2PI = 1.8378770664093453


class OffsetLikelihood(NamedTuple):
    """Arrays of the survey likelihood (directions in ``jaxpalp.grid.DIRECTIONS`` order).

    Attributes:
        offsets_mm: (n_u,) the offset grid (mm), increasing, common to both directions.
        stiffnesses: (n_k,) stiffness levels (Nm/rad).
        depths_mm: (n_d,) the depth grid (mm).
        z_mean, z_sd: (2, n_k, n_d, n_u) of log(F + eps) given a nodule.
        pi_loc: (2, n_d, n_u) probability that the window's maximum lies at the nodule.
        bg_mean, bg_sd: (2, n_k) of log(F + eps) without a nodule.
        near_mean, near_sd: (2, n_k) of log(F + eps) beside a nodule.
        delta_bias_mm, delta_sd_mm: (2,) where a located maximum lies (mm).
        reach_mm: (2, 2) [lo, hi] of the offsets a sweep informs, per direction.
        symmetric: (2,) 1.0 where the direction uses |u|.
        half_window_mm: the window half-width w (mm) the tables were calibrated with.
        eps_n: eps (N) of z = log(F + eps).
        q_near: prior weight of a neighbour's flank in an empty cell's window.
        outlier: outlier weight o.
    """

    offsets_mm: Float[Array, " n_u"]
    stiffnesses: Float[Array, " n_k"]
    depths_mm: Float[Array, " n_d"]
    z_mean: Float[Array, "2 n_k n_d n_u"]
    z_sd: Float[Array, "2 n_k n_d n_u"]
    pi_loc: Float[Array, "2 n_d n_u"]
    bg_mean: Float[Array, "2 n_k"]
    bg_sd: Float[Array, "2 n_k"]
    near_mean: Float[Array, "2 n_k"]
    near_sd: Float[Array, "2 n_k"]
    delta_bias_mm: Float[Array, " 2"]
    delta_sd_mm: Float[Array, " 2"]
    reach_mm: Float[Array, "2 2"]
    symmetric: Float[Array, " 2"]
    half_window_mm: Float[Array, ""]
    eps_n: Float[Array, ""]
    q_near: Float[Array, ""]
    outlier: Float[Array, ""]


def _log_normal_mix(z, mean, sd, outlier):
    """log[(1 - o) N(z; m, s) + o N(z; m, 3 s)]."""
    a = -0.5 * ((z - mean) / sd) ** 2 - jnp.log(sd) - 0.5 * _LOG_2PI
    b = -0.5 * ((z - mean) / (3.0 * sd)) ** 2 - jnp.log(3.0 * sd) - 0.5 * _LOG_2PI
    return jnp.logaddexp(jnp.log1p(-outlier) + a, jnp.log(outlier) + b)


def offset_weights(lik: OffsetLikelihood, direction: Int[Array, ""],
                   u_mm: Float[Array, " c"]) -> tuple[Int[Array, " c"], Float[Array, " c"],
                                                      Bool[Array, " c"]]:
    """Linear interpolation on the offset grid: (left index, weight of the right node,
    within reach) for offsets ``u_mm`` of one direction."""
    u = jnp.where(lik.symmetric[direction] > 0, jnp.abs(u_mm), u_mm)
    g = lik.offsets_mm
    i = jnp.clip(jnp.searchsorted(g, u, side="right") - 1, 0, g.shape[0] - 2)
    w = jnp.clip((u - g[i]) / (g[i + 1] - g[i]), 0.0, 1.0)
    lo, hi = lik.reach_mm[direction, 0], lik.reach_mm[direction, 1]
    return i, w, (u >= lo) & (u <= hi)


def cell_log_lik(
    lik: OffsetLikelihood,
    direction: Int[Array, ""],
    k_index: Int[Array, ""],
    u_mm: Float[Array, " c"],
    f_n: Float[Array, " c"],
    delta_mm: Float[Array, " c"],
) -> tuple[Float[Array, "c n_d"], Float[Array, " c"], Bool[Array, " c"]]:
    """log p(F, delta | d, u) for every depth and log p(F, delta | no nodule), per cell.

    Both are relative to the uniform density of delta (which cancels in Eq. 3).

    Args:
        lik: the likelihood arrays.
        direction: 0 lateral, 1 longitudinal.
        k_index: index into ``lik.stiffnesses``.
        u_mm: (c,) the line's offset from each cell (mm).
        f_n, delta_mm: (c,) the window observations.

    Returns:
        (log_lik_depth (c, n_d), log_lik_none (c,), in_reach (c,)).
    """
    i, w, reach = offset_weights(lik, direction, u_mm)
    mean_t = lik.z_mean[direction, k_index]  # (n_d, n_u)
    sd_t = lik.z_sd[direction, k_index]
    mean = (1 - w)[:, None] * mean_t[:, i].T + w[:, None] * mean_t[:, i + 1].T
    sd = (1 - w)[:, None] * sd_t[:, i].T + w[:, None] * sd_t[:, i + 1].T
    pi = (1 - w)[:, None] * lik.pi_loc[direction][:, i].T \
        + w[:, None] * lik.pi_loc[direction][:, i + 1].T
    z = jnp.log(jnp.maximum(f_n, 0.0) + lik.eps_n)[:, None]
    ll_z = _log_normal_mix(z, mean, sd, lik.outlier)
    two_w = 2.0 * lik.half_window_mm
    dz = (delta_mm[:, None] - lik.delta_bias_mm[direction]) / lik.delta_sd_mm[direction]
    loc = jnp.exp(-0.5 * dz**2) / (lik.delta_sd_mm[direction] * jnp.sqrt(2 * jnp.pi))
    ll_delta = jnp.log(pi * loc * two_w + (1.0 - pi))
    bg = _log_normal_mix(z[:, 0], lik.bg_mean[direction, k_index], lik.bg_sd[direction, k_index],
                         lik.outlier)
    near = _log_normal_mix(z[:, 0], lik.near_mean[direction, k_index],
                           lik.near_sd[direction, k_index], lik.outlier)
    ll_none = jnp.logaddexp(jnp.log1p(-lik.q_near) + bg, jnp.log(lik.q_near) + near)
    return ll_z + ll_delta, ll_none, reach


def response_offset_mm(lik: OffsetLikelihood, k_index: int) -> float:
    """The lateral offset u (mm) where the response given a nodule is largest (mean over
    the depths of the z table at stiffness level ``k_index``)."""
    m = np.asarray(lik.z_mean[0, k_index]).mean(axis=0)
    return float(np.asarray(lik.offsets_mm)[int(np.argmax(m))])


def check_offset_likelihood(lik, where: str = "model") -> OffsetLikelihood:
    """Raise ``ValueError`` naming the field unless ``lik`` is an :class:`OffsetLikelihood`
    with finite tables of consistent shapes."""
    if not isinstance(lik, OffsetLikelihood):
        raise ValueError(f"{where}: expected a survey likelihood with the offset axis "
                         f"(OffsetLikelihood), got {type(lik).__name__}")
    n_k, n_d, n_u = (lik.stiffnesses.shape[0], lik.depths_mm.shape[0], lik.offsets_mm.shape[0])
    for name, shape in (("z_mean", (2, n_k, n_d, n_u)), ("z_sd", (2, n_k, n_d, n_u)),
                        ("pi_loc", (2, n_d, n_u)), ("bg_mean", (2, n_k)), ("bg_sd", (2, n_k))):
        a = getattr(lik, name)
        if tuple(a.shape) != shape:
            raise ValueError(f"{where}.{name}: expected shape {shape}, got {tuple(a.shape)}")
        if not bool(jnp.all(jnp.isfinite(a))):
            raise ValueError(f"{where}.{name}: expected finite values")
    if not bool(jnp.all(lik.z_sd > 0)) or not bool(jnp.all(lik.bg_sd > 0)):
        raise ValueError(f"{where}.z_sd: expected standard deviations > 0")
    return lik

