"""The signal pipeline's constants (:class:`SignalParams`) and their check on the host."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .localise import TACTILE_METHODS
from .savgol import FORCE_ORDER, FORCE_WINDOW
from .tactile import LATERAL_CONTACT_CENTROID_MM, VLM_LINK_LENGTH_MM, VLM_PROBE_ANGLE_DEG
from .tactile_correction import check_tactile_correction

#: Where a lateral sweep's y comes from (``SignalParams.lateral_y``): the tactile fit's
#: centre (the probe's y at the peak plus the fit's offset along the sweep), or the probe's
#: y at the force peak (the paper's).
LATERAL_Y = ("tactile", "peak")


class SignalParams(NamedTuple):
    """Constants of the signal pipeline; defaults suit the VLM rig (10 kHz / 50 / 20 Hz).

    Kept constant across sweeps, as the paper keeps its ALS parameters. Hashable, so it is
    a static argument of the jitted core.

    Attributes:
        savgol_window: Savitzky–Golay window (samples of the force stream), odd.
        savgol_order: Savitzky–Golay polynomial order.
        als_decimation: block-mean factor before the ALS fit (10 kHz -> 100 Hz).
        als_lam: ALS lambda at the decimated rate (per sample; time scale
            lam^(1/4) / rate ~ 0.56 s at 100 Hz, (lam / p)^(1/4) / rate ~ 1.8 s under a
            peak, so the baseline bridges a nodule peak but follows the 2.3 s relaxation).
            The paper's author used lam = 100 on an unstated rate; 1e7 is chosen on the
            synthetic sweeps (1e6: -1.5 % prominence bias, 1e7: within +-1.1 %).
            The tactile fit uses lam x (tactile rate / ALS rate)^4, the same scale.
        als_p: ALS asymmetry (weight above the baseline).
        als_n_iter: ALS reweightings (pybaselines' max_iter).
        motion_fraction: moving when |velocity| >= this x commanded speed.
        guard_start_s: skipped after the start of P3 (ramp and force drop), s.
        guard_end_s: skipped before the end of P3 (deceleration), s.
        min_sweep_s: shortest P3 after the guards, s; shorter is an error.
        min_travel_mm: least travel along the sweep axis in P3, mm; less is "no motion".
        tactile_threshold: tau of the thresholded centroid on the normalised map.
        tactile_method: the tactile x estimate: "sweep" (one radial bump fitted to the
            taxels' frames around the peak, :func:`jaxpalp.signal.tactile_fit.fit_sweep_bump`,
            started from and falling back to "fit"), "fit" (a Gaussian bump fitted to the
            prominence map, :func:`jaxpalp.signal.tactile_fit.fit_bump`; falls back to the
            centroid where ill-posed) or "centroid" (the paper's thresholded centroid,
            biased toward the array's centre).
        tactile_fit_width_mm: prior and starting width (sd, mm) of the fitted bump.
        tactile_fit_width_prior: weight of the width prior (residual on log width).
        tactile_fit_steps: Levenberg-Marquardt steps of the fit.
        tactile_fit_min_taxels: fewest responding taxels for a fit (else the centroid).
        tactile_fit_min_level: a taxel responds at this fraction of the map's maximum.
        tactile_gain_normalise: the fit divides each taxel's prominence by its own
            baseline reading at the peak (:func:`jaxpalp.signal.tactile.gain_normalised_map`).
        tactile_min_baseline: a taxel whose baseline at the peak is below this fraction of
            full scale takes no part in the normalised fit (out of contact).
        tactile_deflection: the fit moves the taxels to where the joint's deflection at the
            peak puts them (:func:`jaxpalp.signal.tactile.joint_deflection`, from the peak
            force and the recording's stiffness).
        tactile_link_length_mm: the probe's joint-to-tip-edge length (mm), for the
            deflection.
        tactile_probe_angle_deg: the link's angle to the surface at zero deflection (deg).
        tactile_contact_centroid_mm: palmar distance of the contact's resultant from the
            tip edge (mm), the lever of the joint torque.
        tactile_sweep_half_s: the sweep fit uses the frames within this many seconds of
            the peak (0.5 s: 15 mm of travel at 30 mm/s either side).
        tactile_sweep_shape_q: prior (and starting) shape q of the sweep fit's profile.
        tactile_sweep_prior: weight of the sweep fit's priors on log width and log q.
        tactile_sweep_steps: Levenberg-Marquardt steps of the sweep fit.
        saturation_margin: a taxel reading >= full scale x (1 - margin) is saturated.
        edge_margin_s: a peak this close to the P3 window's edge is flagged, s.
        peak_fit_s: half-width of the quadratic fit that locates t_peak, s (0: argmax).
        tactile_x_correction: a lateral sweep's calibrated tactile bias, (knots, errors)
            (mm; :mod:`jaxpalp.signal.tactile_correction`), or () for none.
        lateral_y: a lateral sweep's y_n, one of :data:`LATERAL_Y`: "tactile" (the
            probe's y at the peak plus the tactile fit's offset along the sweep, where a
            fit is used) or "peak" (the probe's y at the force peak, the paper's).
    """

    savgol_window: int = FORCE_WINDOW
    savgol_order: int = FORCE_ORDER
    als_decimation: int = 100
    als_lam: float = 1e7
    als_p: float = 0.01
    als_n_iter: int = 5
    motion_fraction: float = 0.5
    guard_start_s: float = 0.25
    guard_end_s: float = 0.1
    min_sweep_s: float = 0.5
    min_travel_mm: float = 5.0
    tactile_threshold: float = 0.5
    tactile_method: str = "sweep"
    tactile_fit_width_mm: float = 4.5
    tactile_fit_width_prior: float = 1.0
    tactile_fit_steps: int = 12
    tactile_fit_min_taxels: int = 3
    tactile_fit_min_level: float = 0.1
    tactile_gain_normalise: bool = True
    tactile_min_baseline: float = 0.02
    tactile_deflection: bool = True
    tactile_link_length_mm: float = VLM_LINK_LENGTH_MM
    tactile_probe_angle_deg: float = VLM_PROBE_ANGLE_DEG
    tactile_contact_centroid_mm: float = LATERAL_CONTACT_CENTROID_MM
    tactile_sweep_half_s: float = 0.5
    tactile_sweep_shape_q: float = 2.0
    tactile_sweep_prior: float = 0.1
    tactile_sweep_steps: int = 40
    saturation_margin: float = 1e-3
    edge_margin_s: float = 0.05
    peak_fit_s: float = 0.1
    tactile_x_correction: tuple = ()
    lateral_y: str = "tactile"


def _check_params(params: SignalParams, n_force: int) -> None:
    if not isinstance(params, SignalParams):
        raise ValueError(f"params: expected a SignalParams, got {type(params).__name__}")
    if params.savgol_window > n_force:
        raise ValueError(f"params.savgol_window: expected at most the {n_force} force "
                         f"samples, got {params.savgol_window}")
    if not 0 < params.als_p < 1:
        raise ValueError(f"params.als_p: expected 0 < p < 1, got {params.als_p}")
    if not params.als_lam > 0:
        raise ValueError(f"params.als_lam: expected a positive lambda, got {params.als_lam}")
    check_tactile_correction(params.tactile_x_correction)
    if params.lateral_y not in LATERAL_Y:
        raise ValueError(f"params.lateral_y: expected one of {LATERAL_Y}, got "
                         f"{params.lateral_y!r}")
    if params.tactile_method not in TACTILE_METHODS:
        raise ValueError(f"params.tactile_method: expected one of {TACTILE_METHODS}, got "
                         f"{params.tactile_method!r}")
    if not (params.tactile_fit_width_mm > 0 and np.isfinite(params.tactile_fit_width_mm)):
        raise ValueError(f"params.tactile_fit_width_mm: expected a finite width > 0 mm, got "
                         f"{params.tactile_fit_width_mm}")
    for name in ("tactile_link_length_mm", "tactile_probe_angle_deg", "tactile_sweep_half_s",
                 "tactile_sweep_shape_q"):
        v = getattr(params, name)
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"params.{name}: expected a finite value > 0, got {v}")
    if not (0 <= params.tactile_contact_centroid_mm < params.tactile_link_length_mm):
        raise ValueError(f"params.tactile_contact_centroid_mm: expected a palmar distance in "
                         f"[0, tactile_link_length_mm = {params.tactile_link_length_mm}) mm, "
                         f"got {params.tactile_contact_centroid_mm}")
    if not params.tactile_probe_angle_deg < 90:
        raise ValueError(f"params.tactile_probe_angle_deg: expected an angle < 90 deg, got "
                         f"{params.tactile_probe_angle_deg}")
    if not (0 <= params.tactile_min_baseline < 1):
        raise ValueError(f"params.tactile_min_baseline: expected a fraction of full scale in "
                         f"[0, 1), got {params.tactile_min_baseline}")
    for name in ("tactile_sweep_steps", "tactile_fit_steps", "als_decimation"):
        v = getattr(params, name)
        if not (isinstance(v, int) and v >= 1):
            raise ValueError(f"params.{name}: expected an int >= 1, got {v}")
