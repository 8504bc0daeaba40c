"""Tactile localisation of the nodule across the sweep (paper Fig. 7, Algorithm 1 l. 21).

Steps, all on fixed shapes:

1. per-taxel baseline correction: each taxel's 20 Hz series minus its own ALS baseline
   over the sweeping period (the same fit as the force, its lambda rescaled to the tactile
   rate so that both baselines have the same time scale) - Fig. 7A;
2. the prominence map at the force-peak instant, linearly interpolated between the two
   tactile frames around it;
3. the normalised map, clipped at 0 and divided by its maximum (Fig. 7B); saturated taxels
   (a reading within ``saturation_margin`` of full scale during the sweep) are set to 0, so
   they take no part in the localisation;
4. sub-taxel interpolation: the thresholded centroid
       (x_c, y_c) = sum_i w_i p_i / sum_i w_i,   w_i = max(m_i - tau, 0),
   of the taxel positions p_i (probe frame, mm) weighted by the normalised map m above a
   threshold tau (default 0.5). Only taxels near the maximum count, so a far taxel's noise
   does not drag the estimate; the estimate moves continuously between taxels as the
   pressure shifts from one to the next. It cannot leave the convex hull of the taxels
   that respond, so a nodule off the array's centre is pulled inward (issue 14);
5. the map fit of issue 14 (:func:`fit_bump`): a Gaussian bump (centre, amplitude,
   width) fitted by least squares to the baseline-corrected map, by a fixed number of
   Levenberg-Marquardt steps from the centroid; its centre may lie beyond the responding
   taxels. Ill-posed maps fall back to the centroid, flagged;
6. the default estimate (:func:`fit_sweep_bump`): one radial bump of a Student-t family
   fitted to every taxel's frames within ``SignalParams.tactile_sweep_half_s`` of the peak,
   as the array slides past the nodule, started from the map fit and falling back to it;
   the taxels' time courses tell the profile's tail, which the map at one instant cannot.
   Figures and limits: docs/tactile.md;
7. before both fits (the default ``SignalParams``), two corrections of what the lateral
   sweep does to the map: each taxel's prominence is divided by its own baseline reading
   at the peak (:func:`gain_normalised_map`: on a palm tilted against the surface the taxels
   nearer the tip are pressed deeper and respond more to the same nodule), and the taxel
   positions are moved to where the deflected palm puts them (:func:`joint_deflection`,
   :func:`deflected_positions`: the joint's deflection at the peak, from the measured force
   and the commanded stiffness).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float, Int

from .als import asls_baseline

#: The tactile x estimates ``SignalParams.tactile_method`` selects.
TACTILE_METHODS = ("sweep", "fit", "centroid")
#: The VLM probe's joint-to-tip-edge link length (mm) and link angle to the surface at zero
#: deflection (deg): the probe description ``jaxpalp.sim.vlm_probe`` builds (the tests check
#: that the two agree); the defaults of the tactile deflection correction.
VLM_LINK_LENGTH_MM = 60.0
VLM_PROBE_ANGLE_DEG = 32.0
#: Palmar distance (mm) from the tip edge to the resultant of the contact pressure in a
#: lateral sweep: a triangular pressure over the ~24 mm of palm in contact under the 25 mm
#: indentation (its resultant at a third of the contact); the lever of the joint torque.
LATERAL_CONTACT_CENTROID_MM = 8.0


def baseline_corrected(
    frames: Float[Array, "n_frames n_taxel"],
    window: Bool[Array, " n_frames"],
    lam: float,
    p: float,
    n_iter: int,
) -> Float[Array, "n_frames n_taxel"]:
    """Each taxel minus its ALS baseline fitted within ``window`` (Fig. 7A)."""
    def one(v):
        return v - asls_baseline(v, lam, p, n_iter, mask=window)[0]

    return jax.vmap(one, in_axes=1, out_axes=1)(frames)


def prominence_map(
    t_frames: Float[Array, " n_frames"],
    corrected: Float[Array, "n_frames n_taxel"],
    t_peak: Float[Array, ""],
) -> Float[Array, " n_taxel"]:
    """Baseline-corrected pressures at ``t_peak`` (s), interpolated between frames."""
    return jax.vmap(lambda v: jnp.interp(t_peak, t_frames, v), in_axes=1)(corrected)


def normalised_map(
    pmap: Float[Array, " n_taxel"], usable: Bool[Array, " n_taxel"]
) -> tuple[Float[Array, " n_taxel"], Bool[Array, ""]]:
    """Clip at 0, zero unusable taxels, divide by the maximum (Fig. 7B).

    Returns:
        (normalised map in [0, 1], whether any usable taxel had a positive prominence).
    """
    m = jnp.where(usable, jnp.maximum(pmap, 0.0), 0.0)
    top = jnp.max(m)
    ok = top > 0
    return jnp.where(ok, m / jnp.where(ok, top, 1.0), 0.0), ok


def subtaxel_position(
    m: Float[Array, " n_taxel"],
    positions_mm: Float[Array, "n_taxel 2"],
    threshold: float = 0.5,
) -> Float[Array, " 2"]:
    """Thresholded centroid of the taxel positions (mm, probe frame) under map m."""
    w = jnp.maximum(m - threshold, 0.0)
    total = jnp.sum(w)
    safe = jnp.where(total > 0, total, 1.0)
    centroid = jnp.sum(w[:, None] * positions_mm, axis=0) / safe
    return jnp.where(total > 0, centroid, positions_mm[jnp.argmax(m)])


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


def joint_deflection(
    force_n: Float[Array, ""],
    stiffness: Float[Array, ""],
    *,
    link_length_mm: float = VLM_LINK_LENGTH_MM,
    angle_deg: float = VLM_PROBE_ANGLE_DEG,
    centroid_mm: float = LATERAL_CONTACT_CENTROID_MM,
    n_iter: int = 12,
) -> Float[Array, ""]:
    """The joint's deflection theta (rad) from the torque balance of the palm's contact.

    K theta = F (L - s_c) cos(alpha_0 - theta): the normal force F (N) acts at palmar
    distance s_c from the tip edge (``centroid_mm``), at the horizontal lever of the
    deflected link; solved by ``n_iter`` fixed-point steps from theta = 0 (a contraction:
    the right-hand side changes by F (L - s_c) sin(alpha) / K ~ 0.1 per rad here), and
    clipped to [0, alpha_0). A stiffness that is not positive and finite gives 0 (no
    correction). Friction torques and the link's inertia are left out.

    Args:
        force_n: contact normal force (N), e.g. the smoothed force at the peak.
        stiffness: joint stiffness K (Nm/rad), the recording's commanded stiffness.
        link_length_mm: joint axis to tip edge along the link, L (mm).
        angle_deg: link angle to the surface at zero deflection, alpha_0 (deg).
        centroid_mm: palmar distance of the contact's resultant from the tip edge (mm).
        n_iter: fixed-point steps (static).
    """
    a0 = jnp.deg2rad(jnp.asarray(angle_deg, jnp.result_type(force_n, float)))
    k = jnp.asarray(stiffness, a0.dtype)
    valid = jnp.isfinite(k) & (k > 0) & jnp.isfinite(force_n)
    lever_m = (link_length_mm - centroid_mm) * 1e-3
    per_k = jnp.where(valid, jnp.maximum(force_n, 0.0) * lever_m / jnp.where(valid, k, 1.0),
                      0.0)

    def step(theta, _):
        return jnp.clip(per_k * jnp.cos(a0 - theta), 0.0, 0.999 * a0), None

    theta, _ = jax.lax.scan(step, jnp.zeros((), a0.dtype), None, length=n_iter)
    return theta


def deflected_positions(
    positions_mm: Float[Array, "n_taxel 2"],
    theta: Float[Array, ""],
    *,
    link_length_mm: float = VLM_LINK_LENGTH_MM,
    angle_deg: float = VLM_PROBE_ANGLE_DEG,
) -> Float[Array, "n_taxel 2"]:
    """Taxel (x, y) (mm, probe frame) on the palm deflected by theta (rad).

    The recording's positions are the zero-deflection projections relative to the
    undeflected tip edge (the reported probe x, y): x_i = -s_i cos(alpha_0) for a taxel at
    palmar distance s_i. Rotated about the joint, L cos(alpha_0) behind the tip edge, the
    taxel projects at x_i' = (L - s_i) cos(alpha_0 - theta) - L cos(alpha_0); y is across
    the palm and does not move. theta = 0 returns the positions unchanged, and so does a
    layout with a taxel ahead of the tip edge (x > 0): its reported point is not the tip
    edge (the recording format's default layout is centred on the reported point), so
    the rotation about the joint is not known.
    """
    a0 = jnp.deg2rad(jnp.asarray(angle_deg, positions_mm.dtype))
    s = -positions_mm[:, 0] / jnp.cos(a0)
    x = (link_length_mm - s) * jnp.cos(a0 - theta) - link_length_mm * jnp.cos(a0)
    on_palm = jnp.all((s >= 0) & (s <= link_length_mm))
    return jnp.where(on_palm, jnp.stack([x, positions_mm[:, 1]], axis=1), positions_mm)


def gain_normalised_map(
    pmap: Float[Array, " n_taxel"],
    baseline: Float[Array, " n_taxel"],
    usable: Bool[Array, " n_taxel"],
    min_baseline: float,
) -> tuple[Float[Array, " n_taxel"], Bool[Array, " n_taxel"]]:
    """Each taxel's prominence divided by its own baseline reading at the peak.

    On a foundation whose pressure is proportional to the local indentation, a nodule that
    thins the layer to h under a taxel raises that taxel's pressure by the factor H / h
    whatever the taxel's indentation: the relative rise (prominence / baseline) is a
    function of the distance to the nodule alone, while the plain prominence also carries
    the indentation, which grows toward the tip on a tilted palm. Taxels whose baseline is
    below ``min_baseline`` (out of contact, or no baseline) take no part.

    Returns:
        (relative prominences (0 where not usable), the taxels still usable).
    """
    ok = usable & jnp.isfinite(baseline) & (baseline >= min_baseline)
    return jnp.where(ok, pmap / jnp.where(ok, baseline, 1.0), 0.0), ok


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


def tactile_position(
    pmap: Float[Array, " n_taxel"],
    norm: Float[Array, " n_taxel"],
    usable: Bool[Array, " n_taxel"],
    positions_mm: Float[Array, "n_taxel 2"],
    params,
    *,
    baseline: Float[Array, " n_taxel"] | None = None,
    full_scale: Float[Array, ""] | float = 1.0,
    force_n: Float[Array, ""] | None = None,
    stiffness: Float[Array, ""] | None = None,
    series: TactileSeries | None = None,
) -> tuple[Float[Array, " 2"], Bool[Array, ""]]:
    """Nodule (x, y) in the probe frame (mm) by ``params.tactile_method`` (a
    ``jaxpalp.signal.SignalParams``), and whether it is the bump fit's (False: the centroid,
    chosen or as the fit's fallback).

    With ``"fit"``, the map is first divided by the taxels' baselines
    (:func:`gain_normalised_map`, where ``params.tactile_gain_normalise`` and a baseline is
    given) and the positions are deflected by the joint's deflection
    (:func:`joint_deflection` from ``force_n`` and ``stiffness``, where
    ``params.tactile_deflection`` and both are given); the fallback centroid then uses the
    same corrected map and positions. ``"sweep"`` (the default) starts from that fit and
    fits one bump to the frames around the peak (:func:`fit_sweep_bump`, the frames
    divided by their baselines likewise) where ``series`` is given; where that fit is
    ill-posed it keeps the map's. ``"centroid"`` is the estimate before issue 14, without
    either correction. With ``params.tactile_deflection`` but no ``force_n`` or
    ``stiffness``, the result is the map fit without the corrections (the estimate before
    them): the gain correction alone moves the fit the wrong way (docs/tactile.md).

    Args:
        pmap: baseline-corrected prominences at the peak, (n_taxel,).
        norm: the normalised map (:func:`normalised_map`), (n_taxel,).
        usable: taxels that may take part (not saturated), (n_taxel,).
        positions_mm: taxel (x, y) in the probe frame (mm), (n_taxel, 2), at zero
            deflection (the recording's).
        params: the pipeline's constants (static).
        baseline: each taxel's baseline reading at the peak (tactile units), (n_taxel,).
        full_scale: the tactile full scale (``params.tactile_min_baseline`` is a fraction
            of it).
        force_n: the normal force at the peak (N).
        stiffness: the joint stiffness of the sweep (Nm/rad).
        series: the taxels' frames around the peak (:class:`TactileSeries`), for
            ``"sweep"``.
    """
    if params.tactile_method == "centroid":
        return (subtaxel_position(norm, positions_mm, params.tactile_threshold),
                jnp.asarray(False))
    if params.tactile_deflection and (force_n is None or stiffness is None):
        # the corrections belong together (the gain alone makes the map fit worse); a
        # caller without the stiffness keeps the map fit it had before them
        params = params._replace(tactile_method="fit", tactile_gain_normalise=False,
                                 tactile_deflection=False)
    if params.tactile_gain_normalise and baseline is not None:
        pmap, usable = gain_normalised_map(pmap, baseline, usable,
                                           params.tactile_min_baseline * full_scale)
    if params.tactile_deflection and force_n is not None and stiffness is not None:
        geometry = dict(link_length_mm=params.tactile_link_length_mm,
                        angle_deg=params.tactile_probe_angle_deg)
        theta = joint_deflection(force_n, stiffness,
                                 centroid_mm=params.tactile_contact_centroid_mm, **geometry)
        positions_mm = deflected_positions(positions_mm, theta, **geometry)
    fit = fit_bump(pmap, usable, positions_mm, threshold=params.tactile_threshold,
                   width_mm=params.tactile_fit_width_mm,
                   width_prior=params.tactile_fit_width_prior,
                   n_steps=params.tactile_fit_steps,
                   min_taxels=params.tactile_fit_min_taxels,
                   min_level=params.tactile_fit_min_level)
    if params.tactile_method != "sweep" or series is None:
        return fit.position_mm, fit.ok
    values, use = series.corrected, series.usable
    if params.tactile_gain_normalise:
        min_base = params.tactile_min_baseline * full_scale
        use = use & jnp.isfinite(series.baseline) & (series.baseline >= min_base)
        values = values / jnp.where(use, series.baseline, 1.0)
    sweep = fit_sweep_bump(values, use, positions_mm, series.shift_mm, fit.position_mm,
                           width_mm=params.tactile_fit_width_mm,
                           shape_q=params.tactile_sweep_shape_q,
                           prior=params.tactile_sweep_prior,
                           n_steps=params.tactile_sweep_steps,
                           min_taxels=params.tactile_fit_min_taxels,
                           min_level=params.tactile_fit_min_level)
    return jnp.where(sweep.ok, sweep.position_mm, fit.position_mm), fit.ok | sweep.ok
