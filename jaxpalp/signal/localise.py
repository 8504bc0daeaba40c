"""The nodule's tactile position at the force peak (Algorithm 1, line 21) by the method
``SignalParams.tactile_method`` selects: the thresholded centroid, the map fit or the
sweep fit (:mod:`jaxpalp.signal.tactile`, :mod:`jaxpalp.signal.tactile_fit`), with the
corrections of the map that belong to the fits."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Bool, Float

from .tactile import deflected_positions, gain_normalised_map, joint_deflection, subtaxel_position
from .tactile_fit import TactileSeries, fit_bump, fit_sweep_bump

#: The tactile x estimates ``SignalParams.tactile_method`` selects.
TACTILE_METHODS = ("sweep", "fit", "centroid")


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
    ill-posed it keeps the map's. ``"centroid"`` is the paper's thresholded centroid, without
    either correction. With ``params.tactile_deflection`` but no ``force_n`` or
    ``stiffness``, the result is the map fit without either correction: the gain
    correction alone moves the fit the wrong way (docs/tactile.md).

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
        # caller without the stiffness gets the map fit without either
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
