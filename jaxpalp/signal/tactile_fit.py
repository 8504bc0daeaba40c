"""Fits of a bump to the tactile response: where the nodule is when the centroid cannot
say (its estimate cannot leave the hull of the responding taxels).

* :func:`fit_bump`: a Gaussian bump (centre, amplitude, width) fitted by least squares to
  the baseline-corrected map at the peak, by a fixed number of Levenberg-Marquardt steps
  from the thresholded centroid; its centre may lie beyond the responding taxels.
  Ill-posed maps fall back to the centroid, flagged (:class:`TactileFit`).
* :func:`fit_sweep_bump`: one radial bump of a Student-t family fitted to every taxel's
  frames around the peak (:class:`TactileSeries`), as the array slides past the nodule,
  started from the map fit and falling back to it: the taxels' time courses tell the
  profile's tail, which the map at one instant cannot. Figures and limits:
  docs/tactile.md.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .tactile import subtaxel_position


class TactileFit(NamedTuple):
    """A bump fitted to the prominence map (:func:`fit_bump`).

    Attributes:
        position_mm: (x, y) of the nodule in the probe frame (mm): the fitted centre, or the
            thresholded centroid where the fit fell back.
        ok: True where the fit was used, False where it fell back to the centroid.
        width_mm: fitted standard deviation of the bump (mm); NaN-free but meaningless
            where ``ok`` is False.
        n_responding: usable taxels at or above ``min_level`` of the map's maximum.
    """

    position_mm: Float[Array, " 2"]
    ok: Bool[Array, ""]
    width_mm: Float[Array, ""]
    n_responding: Int[Array, ""]


def array_geometry(positions_mm: Float[Array, "n_taxel 2"]) -> tuple[Array, Array, Array]:
    """Centre (mean taxel position, mm), radius (farthest taxel from it, mm) and pitch
    (smallest distance between two taxels, mm) of a taxel layout."""
    centre = jnp.mean(positions_mm, axis=0)
    radius = jnp.max(jnp.linalg.norm(positions_mm - centre, axis=1))
    d = jnp.linalg.norm(positions_mm[:, None, :] - positions_mm[None, :, :], axis=-1)
    n = positions_mm.shape[0]
    pitch = jnp.min(jnp.where(jnp.eye(n, dtype=bool), jnp.inf, d))
    return centre, radius, jnp.where(n > 1, pitch, 0.0)


def fit_bump(
    pmap: Float[Array, " n_taxel"],
    usable: Bool[Array, " n_taxel"],
    positions_mm: Float[Array, "n_taxel 2"],
    *,
    threshold: float = 0.5,
    width_mm: float = 4.5,
    width_prior: float = 1.0,
    n_steps: int = 12,
    min_taxels: int = 3,
    min_level: float = 0.1,
) -> TactileFit:
    """Nodule position from a least-squares Gaussian bump fitted to the prominence map.

    Model of the baseline-corrected prominence of taxel i at p_i (probe frame, mm):

        m_i = A exp(-|p_i - c|^2 / (2 s^2)),

    with centre c (mm), amplitude A and width s (mm) unknown. Unlike the centroid
    (:func:`subtaxel_position`), the centre may lie outside the responding taxels' hull:
    the decay of the map across the array tells how far the bump's top lies beyond them.
    The map is scaled by its usable maximum; unusable taxels (saturated, or NaN) take no
    part. Fitted by ``n_steps`` Levenberg-Marquardt steps on (c, log A, log s), started
    from the thresholded centroid with s = ``width_mm``, with a weak Gaussian prior of
    ``width_prior`` (residual weight, on log s) that holds s near ``width_mm`` when the
    map alone cannot fix it (a nodule beyond the array's edge, few taxels responding).
    Fixed shapes and no Python control flow on traced values: jit and vmap safe.

    Falls back to the centroid (``ok`` False) when fewer than ``min_taxels`` usable taxels
    reach ``min_level`` of the maximum, when no taxel is positive, when the result is not
    finite, or when it lies farther than 1.5 x the array radius + the pitch from the
    array's centre (:func:`array_geometry`).

    Args:
        pmap: baseline-corrected taxel prominences at the peak (tactile units), (n_taxel,).
        usable: taxels that may take part (not saturated), (n_taxel,).
        positions_mm: taxel (x, y) in the probe frame (mm), (n_taxel, 2).
        threshold: tau of the fallback centroid on the normalised map.
        width_mm: prior (and starting) bump width s (mm).
        width_prior: weight of the prior residual log(s / width_mm) (0: none).
        n_steps: Levenberg-Marquardt steps (static).
        min_taxels: fewest responding taxels for a fit.
        min_level: a taxel responds at or above this fraction of the maximum.

    Returns:
        TactileFit (position in mm, ok flag, width in mm, number of responding taxels).
    """
    dtype = positions_mm.dtype
    finite = jnp.isfinite(pmap)
    use = usable & finite
    y_raw = jnp.where(use, pmap, 0.0)
    top = jnp.max(jnp.where(use, y_raw, 0.0))
    positive = top > 0
    y = y_raw / jnp.where(positive, top, 1.0)
    w = use.astype(dtype)
    n_resp = jnp.sum(use & (y >= min_level)).astype(jnp.int32)
    centroid = subtaxel_position(jnp.where(use, jnp.maximum(y, 0.0), 0.0), positions_mm,
                                 threshold)
    log_w0 = jnp.log(jnp.asarray(width_mm, dtype))
    lam_prior = jnp.asarray(width_prior, dtype)

    def residuals(theta):
        c, log_a, log_s = theta[:2], theta[2], theta[3]
        d2 = jnp.sum((positions_mm - c) ** 2, axis=1)
        model = jnp.exp(log_a - 0.5 * d2 * jnp.exp(-2.0 * log_s))
        return jnp.concatenate([w * (model - y), lam_prior[None] * (log_s - log_w0)[None]])

    d2_0 = jnp.sum((positions_mm - centroid) ** 2, axis=1)
    # amplitude that makes the bump at the centroid meet the map's maximum at its taxel
    log_a0 = 0.5 * d2_0[jnp.argmax(jnp.where(use, y, -jnp.inf))] / width_mm**2
    theta0 = jnp.concatenate([centroid, jnp.stack([log_a0, log_w0])]).astype(dtype)
    theta = _levenberg_marquardt(residuals, theta0, n_steps)

    centre, radius, pitch = array_geometry(positions_mm)
    c_fit = theta[:2]
    near = jnp.linalg.norm(c_fit - centre) <= 1.5 * radius + pitch
    ok = positive & (n_resp >= min_taxels) & jnp.all(jnp.isfinite(theta)) & near
    position = jnp.where(ok, c_fit, centroid)
    return TactileFit(position, ok, jnp.where(ok, jnp.exp(theta[3]), width_mm), n_resp)


class TactileSeries(NamedTuple):
    """The taxels' frames around the peak, for :func:`fit_sweep_bump` (process's inputs).

    Attributes:
        corrected: baseline-corrected readings, (n_frames, n_taxel).
        baseline: each taxel's baseline (the reading minus ``corrected``), same shape.
        usable: frames and taxels that may take part (near the peak, within the sweeping
            period, not saturated), same shape.
        shift_mm: the probe's (x, y) at each frame minus its (x, y) at the peak (mm),
            (n_frames, 2): how far the array has moved past the nodule.
    """

    corrected: Float[Array, "n_frames n_taxel"]
    baseline: Float[Array, "n_frames n_taxel"]
    usable: Bool[Array, "n_frames n_taxel"]
    shift_mm: Float[Array, "n_frames 2"]


def fit_sweep_bump(
    series: Float[Array, "n_frames n_taxel"],
    weight: Bool[Array, "n_frames n_taxel"],
    positions_mm: Float[Array, "n_taxel 2"],
    shift_mm: Float[Array, "n_frames 2"],
    start_mm: Float[Array, " 2"],
    *,
    width_mm: float = 4.5,
    shape_q: float = 2.0,
    prior: float = 0.1,
    n_steps: int = 40,
    min_taxels: int = 3,
    min_level: float = 0.1,
) -> TactileFit:
    """Nodule position from one radial bump fitted to the taxels' frames across the sweep.

    As the array slides past the nodule, taxel i at p_i (probe frame at the peak instant)
    passes it along its own line: at frame t it lies at p_i + d_t (``shift_mm``) from the
    peak's frame. A radially symmetric bump seen along lines at different distances from
    its centre tells its radial profile (from the taxels' time courses) as well as where
    its centre lies (from how the lines compare), without assuming the profile's shape
    beyond a family:

        m_it = A (1 + |p_i + d_t - c|^2 / (2 q s^2))^(-q),

    a Pearson-VII / Student-t profile: q = 2.5 is the Boussinesq point load's, large q a
    Gaussian, small q a heavy tail. Unknown c (mm), A, s (mm) and q, fitted by
    ``n_steps`` Levenberg-Marquardt steps on (c, log A, log s, log q) from ``start_mm``,
    with weak priors (residual weight ``prior``) holding log s near log ``width_mm`` and
    log q near log ``shape_q`` where the data cannot tell. The series is scaled by its
    usable maximum. The map at one instant (:func:`fit_bump`) must take the profile's
    shape as given; its extrapolation past the ring is only as good as that guess.

    ``ok`` is False where fewer than ``min_taxels`` taxels reach ``min_level`` of the
    maximum within the usable frames, where no frame is positive, where the result is not
    finite, or where the centre lies farther than 1.5 x the array radius + the pitch from
    the array's centre (:func:`array_geometry`). Fixed shapes: jit and vmap safe.

    Args:
        series: each taxel's bump series (relative rises or prominences), (n_frames,
            n_taxel).
        weight: frames and taxels that take part, same shape.
        positions_mm: taxel (x, y) in the probe frame at the peak (mm), (n_taxel, 2).
        shift_mm: the probe's displacement at each frame from the peak's (mm), (n_frames,
            2).
        start_mm: starting centre (mm), e.g. :func:`fit_bump`'s.
        width_mm, shape_q: prior (and starting) width s (mm) and shape q.
        prior: weight of the priors on log s and log q.
        n_steps: Levenberg-Marquardt steps (static).
        min_taxels, min_level: as in :func:`fit_bump`, over the usable frames.

    Returns:
        TactileFit (position in mm, ok flag, width s in mm, number of responding taxels).
    """
    dtype = positions_mm.dtype
    use = weight & jnp.isfinite(series)
    y_raw = jnp.where(use, series, 0.0)
    top = jnp.max(y_raw)
    positive = top > 0
    y = y_raw / jnp.where(positive, top, 1.0)
    w = use.astype(dtype)
    n_resp = jnp.sum(jnp.any(use & (y >= min_level), axis=0)).astype(jnp.int32)
    pts = positions_mm[None, :, :] + shift_mm[:, None, :]  # (n_frames, n_taxel, 2)
    log_s0 = jnp.log(jnp.asarray(width_mm, dtype))
    log_q0 = jnp.log(jnp.asarray(shape_q, dtype))
    lam = jnp.asarray(prior, dtype)

    def residuals(theta):
        c, log_a, log_s, log_q = theta[:2], theta[2], theta[3], theta[4]
        q = jnp.exp(log_q)
        d2 = jnp.sum((pts - c) ** 2, axis=-1)
        model = jnp.exp(log_a - q * jnp.log1p(0.5 * d2 * jnp.exp(-2.0 * log_s) / q))
        return jnp.concatenate([(w * (model - y)).ravel(),
                                lam[None] * (log_s - log_s0)[None],
                                lam[None] * (log_q - log_q0)[None]])

    theta0 = jnp.concatenate([jnp.asarray(start_mm, dtype),
                              jnp.stack([jnp.zeros((), dtype), log_s0, log_q0])])
    theta = _levenberg_marquardt(residuals, theta0, n_steps)
    centre, radius, pitch = array_geometry(positions_mm)
    near = jnp.linalg.norm(theta[:2] - centre) <= 1.5 * radius + pitch
    ok = positive & (n_resp >= min_taxels) & jnp.all(jnp.isfinite(theta)) & near
    position = jnp.where(ok, theta[:2], jnp.asarray(start_mm, dtype))
    return TactileFit(position, ok, jnp.where(ok, jnp.exp(theta[3]), width_mm), n_resp)


def _levenberg_marquardt(residuals, theta0, n_steps: int):
    """``n_steps`` damped Gauss-Newton steps on sum(residuals(theta)^2) (fixed shapes)."""
    n = theta0.shape[0]
    dtype = theta0.dtype

    def cost(theta):
        r = residuals(theta)
        return jnp.sum(r * r)

    def step(carry, _):
        theta, mu, c0 = carry
        r = residuals(theta)
        jac = jax.jacfwd(residuals)(theta)
        g = jac.T @ r
        h = jac.T @ jac
        h_damped = h + mu * (jnp.diag(jnp.diag(h)) + 1e-9 * jnp.eye(n, dtype=dtype))
        trial = theta + jnp.linalg.solve(h_damped, -g)
        c1 = cost(trial)
        better = jnp.isfinite(c1) & (c1 < c0)
        theta = jnp.where(better, trial, theta)
        mu = jnp.where(better, mu * 0.3, mu * 10.0)
        return (theta, jnp.clip(mu, 1e-8, 1e8), jnp.where(better, c1, c0)), None

    init = (theta0, jnp.asarray(1e-2, dtype), cost(theta0))
    (theta, _, _), _ = jax.lax.scan(step, init, None, length=n_steps)
    return theta
