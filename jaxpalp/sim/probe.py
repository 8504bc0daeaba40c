"""The VLM probe: a variable-stiffness revolute joint, a tip link with a palmar tactile skin,
and the sensors (ATI Nano25 force/torque, capacitive CySkin taxels).

Geometry (paper, "Variable stiffness palpation: The VLM probe" and Fig. 1): the tip link
hangs from the joint at 32 degrees to the phantom surface; the contact line runs along the
underside (palmar side) of the link from the tip edge (s = 0) toward the joint (s = L). A
contact force rotates the link about the joint by theta against the carbon-rod spring K
(Nm/rad), flattening it (angle 32 deg - theta). The F/T sensor sits at the wrist, above
the joint: it measures the contact force minus the link's inertial force.

The joint stiffness K is a traced leaf (``jax.grad`` w.r.t. K works); the 15 calibrated
levels of the paper are ``jaxpalp.grid.PAPER_STIFFNESSES`` (see ``vlm_probe``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..grid import PAPER_STIFFNESSES, PROBE_STIFFNESS_RANGE
from ..recording import DEFAULT_TAXEL_POSITIONS_MM

#: The paper's probe angle to the phantom surface (deg).
PROBE_ANGLE_DEG = 32.0
#: Palmar distance (mm) from the tip edge to the centre of the taxel module.
TAXEL_CENTRE_S_MM = 14.0


class Probe(NamedTuple):
    """The VLM probe (a PyTree; every leaf may be traced).

    Attributes:
        stiffness: joint stiffness K (Nm/rad), 0.65-0.94 for the VLM probe.
        link_length_mm: joint axis to tip edge along the link, L (mm).
        palmar_length_mm: length of the contact (palmar) surface from the tip edge (mm).
        width_mm: width of the palmar surface across the link (mm).
        angle_deg: link angle to the surface at zero deflection (deg), 32 in the paper.
        inertia_kg_m2: tip-link moment of inertia about the joint (kg m^2).
        damping_nms_per_rad: joint viscous damping (N m s / rad).
        link_mass_kg: tip-link mass (kg), for the inertial force at the wrist sensor.
        stop_angle_deg: the link hits its mechanical stop at this angle to the surface.
        axis_misalignment_deg: tilt of the joint axis (the play the paper describes in
            its P3) through which a friction force along y (lateral sweep) loads the joint.
        force_noise_n: white-noise sd of the F/T sensor's z force (N) at 10 kHz.
        force_resolution_n: quantisation step of the F/T sensor's z force (N).
        taxel_s_mm: (n_taxel,) palmar distance of each taxel from the tip edge (mm).
        taxel_w_mm: (n_taxel,) offset of each taxel across the palm (mm), +y.
        taxel_noise: sd of a taxel reading (tactile units, full scale 1).
        taxel_saturation_kpa: pressure scale of the capacitive taxel's saturation (kPa).
    """

    stiffness: Float[Array, ""]
    link_length_mm: Float[Array, ""]
    palmar_length_mm: Float[Array, ""]
    width_mm: Float[Array, ""]
    angle_deg: Float[Array, ""]
    inertia_kg_m2: Float[Array, ""]
    damping_nms_per_rad: Float[Array, ""]
    link_mass_kg: Float[Array, ""]
    stop_angle_deg: Float[Array, ""]
    axis_misalignment_deg: Float[Array, ""]
    force_noise_n: Float[Array, ""]
    force_resolution_n: Float[Array, ""]
    taxel_s_mm: Float[Array, " n_taxel"]
    taxel_w_mm: Float[Array, " n_taxel"]
    taxel_noise: Float[Array, ""]
    taxel_saturation_kpa: Float[Array, ""]

    def with_stiffness(self, stiffness) -> Probe:
        """The same probe at another joint stiffness (Nm/rad), unvalidated (traceable)."""
        return self._replace(stiffness=jnp.asarray(stiffness, jnp.float32))

    @property
    def taxel_positions_mm(self) -> np.ndarray:
        """Taxel (x, y) in the probe frame (mm), (n_taxel, 2): projected on the surface at
        zero deflection, relative to the undeflected tip edge (the reported probe x, y)."""
        ca = np.cos(np.deg2rad(np.asarray(self.angle_deg, np.float64)))
        return np.stack(
            [-np.asarray(self.taxel_s_mm, np.float64) * ca, np.asarray(self.taxel_w_mm)], -1
        )


def vlm_probe(
    stiffness: float = 0.68,
    *,
    link_length_mm: float = 60.0,
    palmar_length_mm: float = 40.0,
    width_mm: float = 20.0,
    angle_deg: float = PROBE_ANGLE_DEG,
    inertia_kg_m2: float = 6.0e-5,
    damping_nms_per_rad: float = 5.0e-4,
    link_mass_kg: float = 0.03,
    stop_angle_deg: float = 2.0,
    axis_misalignment_deg: float = 6.0,
    force_noise_n: float = 0.006,
    force_resolution_n: float = 1.0 / 160.0,
    taxel_noise: float = 0.004,
    taxel_saturation_kpa: float = 40.0,
    taxel_positions_mm=None,
    stiffness_range: tuple[float, float] = PROBE_STIFFNESS_RANGE,
) -> Probe:
    """The VLM probe with the ATI Nano25 and a CySkin-like 7-taxel module (validated).

    The default taxel layout is ``jaxpalp.recording.DEFAULT_TAXEL_POSITIONS_MM`` (a centre
    and a ring of 6 at 6 mm), centred ``TAXEL_CENTRE_S_MM`` up the palm from the tip edge.
    Inertia, damping and link mass are not given by the paper; they are chosen so that the
    joint's natural frequency in contact lies near the 20 Hz band of the stick-slip
    oscillations (paper Fig. 8, 10). The F/T figures follow the Nano25 SI-125-3's
    resolution of a few hundredths of a newton (here its 1/160 N counts step, plus noise).
    The other arguments are the fields of ``Probe`` of those names.

    Args:
        stiffness: joint stiffness K (Nm/rad), in ``stiffness_range``.
        taxel_positions_mm: optional (n_taxel, 2) taxel (x, y) in the probe frame (mm)
            relative to the undeflected tip edge, x <= 0 (toward the joint).
        stiffness_range: allowed (min, max) stiffness (Nm/rad).

    Raises:
        ValueError: naming the field, for a stiffness outside the range, a non-positive
            geometric or dynamic parameter, or taxels off the palm.
    """
    lo, hi = stiffness_range
    if not (np.isfinite(stiffness) and lo - 1e-9 <= stiffness <= hi + 1e-9):
        raise ValueError(
            f"Probe.stiffness: expected a stiffness in [{lo}, {hi}] Nm/rad, got {stiffness}"
        )
    positive = {
        "link_length_mm": link_length_mm,
        "palmar_length_mm": palmar_length_mm,
        "width_mm": width_mm,
        "inertia_kg_m2": inertia_kg_m2,
        "damping_nms_per_rad": damping_nms_per_rad,
        "link_mass_kg": link_mass_kg,
        "taxel_saturation_kpa": taxel_saturation_kpa,
    }
    for name, v in positive.items():
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"Probe.{name}: expected a finite value > 0, got {v}")
    for name, v in (("force_noise_n", force_noise_n), ("force_resolution_n", force_resolution_n),
                    ("taxel_noise", taxel_noise),
                    ("axis_misalignment_deg", axis_misalignment_deg)):
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"Probe.{name}: expected a finite value >= 0, got {v}")
    if not (0.0 < stop_angle_deg < angle_deg < 90.0):
        raise ValueError(
            f"Probe.angle_deg/stop_angle_deg: expected 0 < stop ({stop_angle_deg}) < angle "
            f"({angle_deg}) < 90 deg"
        )
    if palmar_length_mm >= link_length_mm:
        raise ValueError(
            f"Probe.palmar_length_mm: expected < link_length_mm = {link_length_mm}, "
            f"got {palmar_length_mm}"
        )
    s, w = _taxels_on_palm(taxel_positions_mm, angle_deg, palmar_length_mm, width_mm)
    f32 = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Probe(
        stiffness=f32(stiffness),
        link_length_mm=f32(link_length_mm),
        palmar_length_mm=f32(palmar_length_mm),
        width_mm=f32(width_mm),
        angle_deg=f32(angle_deg),
        inertia_kg_m2=f32(inertia_kg_m2),
        damping_nms_per_rad=f32(damping_nms_per_rad),
        link_mass_kg=f32(link_mass_kg),
        stop_angle_deg=f32(stop_angle_deg),
        axis_misalignment_deg=f32(axis_misalignment_deg),
        force_noise_n=f32(force_noise_n),
        force_resolution_n=f32(force_resolution_n),
        taxel_s_mm=f32(s),
        taxel_w_mm=f32(w),
        taxel_noise=f32(taxel_noise),
        taxel_saturation_kpa=f32(taxel_saturation_kpa),
    )


#: The 15 calibrated stiffness levels (Nm/rad) usable as presets: vlm_probe(PRESETS[i]).
PRESETS: tuple[float, ...] = PAPER_STIFFNESSES


def _taxels_on_palm(taxel_positions_mm, angle_deg, palmar_length_mm, width_mm):
    """Palmar distance s (mm) from the tip edge and offset w (mm) across the palm of each
    taxel, from its (x, y) in the probe frame (the default layout if None); refuses taxels
    off the palm."""
    ca = np.cos(np.deg2rad(angle_deg))
    if taxel_positions_mm is None:
        xy = np.asarray(DEFAULT_TAXEL_POSITIONS_MM, np.float64) + [-TAXEL_CENTRE_S_MM * ca, 0]
    else:
        xy = np.asarray(taxel_positions_mm, np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 1:
            raise ValueError(
                f"Probe.taxel_positions_mm: expected shape (n_taxel, 2), got {xy.shape}"
            )
    s = -xy[:, 0] / ca
    if not (np.all(np.isfinite(xy)) and np.all(s >= 0) and np.all(s <= palmar_length_mm)
            and np.all(np.abs(xy[:, 1]) <= width_mm / 2)):
        raise ValueError(
            "Probe.taxel_positions_mm: expected taxels on the palm: x in "
            f"[{-palmar_length_mm * ca:.1f}, 0] mm, |y| <= {width_mm / 2} mm"
        )
    return s, xy[:, 1]
