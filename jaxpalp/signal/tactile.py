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
   that respond, so a nodule off the array's centre is pulled inward: the bump fits of
   :mod:`jaxpalp.signal.tactile_fit` (the map at the peak, then the frames around it) are
   the default estimate (:func:`jaxpalp.signal.localise.tactile_position`);
5. before the fits (the default ``SignalParams``), two corrections of what the lateral
   sweep does to the map: each taxel's prominence is divided by its own baseline reading
   at the peak (:func:`gain_normalised_map`: on a palm tilted against the surface the taxels
   nearer the tip are pressed deeper and respond more to the same nodule), and the taxel
   positions are moved to where the deflected palm puts them (:func:`joint_deflection`,
   :func:`deflected_positions`: the joint's deflection at the peak, from the measured force
   and the commanded stiffness).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .als import asls_baseline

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


