"""Contact mechanics of the palmar line on the phantom: a Winkler foundation with Ogden
strain hardening, integrated in closed form, and the link's mechanical stop.

The palmar line of the tip link (s = 0 at the tip edge) presses into a Winkler foundation
whose modulus at a surface point is c_W E / h(x, y), with E = 3 mu (incompressible) and h
the local silicone thickness above rigid matter (the table, or a nodule:
``phantom.layer_thickness_mm``). Pressure hardens with strain as an Ogden solid does
(``ogden_hardening``): p = c_W E eps (1 + g eps^2) with eps = delta / h
(``winkler_pressure_kpa``). The penetration along the line is linear within each of a few
contact segments (``segment_fields`` samples the phantom there), so the force and the
moment about the joint are integrated in closed form (``contact_force``) and are smooth
(C1) in the joint angle: no quadrature ripple that could masquerade as a physical
oscillation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .phantom import Phantom, layer_thickness_mm, surface_height_mm
from .probe import Probe

#: Winkler calibration factor c_W: foundation modulus = c_W E / h. A Winkler bed under a
#: finite punch is softer than the elastic layer it stands for (no shear coupling); the
#: factor brings the lateral baseline force to a few N on the paper's phantom.
WINKLER_FACTOR = 1.6
#: Strain at which the polynomial hardening matches the Ogden uniaxial response.
OGDEN_MATCH_STRAIN = 0.3
#: Stiffness of the link's mechanical stop (Nm/rad) and its smoothing (rad).
STOP_STIFFNESS_NM_PER_RAD = 40.0
STOP_SMOOTHING_RAD = 0.01


def ogden_hardening(alpha, strain: float = OGDEN_MATCH_STRAIN):
    """Coefficient g of the hardening p = E eps (1 + g eps^2), matched to an Ogden solid.

    The incompressible one-term Ogden solid in uniaxial compression (stretch l = 1 - eps)
    has nominal stress (2 mu / alpha) (l^(-alpha/2 - 1) - l^(alpha - 1)); g makes the
    polynomial agree with it at ``strain`` (the polynomial keeps the contact integrals in
    closed form and stays finite where a local strain exceeds 1 over a shallow nodule).
    """
    lam = 1.0 - strain
    ogden = (2.0 / alpha) * (lam ** (-alpha / 2.0 - 1.0) - lam ** (alpha - 1.0))
    return (ogden / (3.0 * strain) - 1.0) / strain**2


def _relu_pow(x, n: int):
    return jnp.maximum(x, 0.0) ** n


def contact_force(theta, zj_mm, surf_mm, inv_h, probe: Probe, phantom: Phantom, edges):
    """Closed-form contact force and moment of the palmar line on the Winkler foundation.

    Penetration at palmar distance s: delta(s) = h_surf - z_j + (L - s) sin(alpha), with
    alpha = alpha_0 - theta; on segment k it is linear in s, with the segment's surface
    height ``surf_mm[k]`` and foundation compliance ``inv_h[k]``. With J_m = int relu(u)^m
    du, the force and moment integrals of relu(delta)^n are exact (C1 in theta).

    Args:
        theta: joint deflection (rad).
        zj_mm: joint height (mm) above the nominal surface plane.
        surf_mm: (n_seg,) surface height (mm) at the segments.
        inv_h: (n_seg,) 1 / local silicone thickness (1/mm) at the segments.
        probe, phantom: the probe and the phantom.
        edges: (n_seg + 1,) palmar segment boundaries (mm), static.

    Returns:
        (normal force N, moment about the joint N mm, horizontal lever arm mm, contact
        length mm).
    """
    alpha = jnp.deg2rad(probe.angle_deg) - theta
    sa = jnp.maximum(jnp.sin(alpha), 0.02)
    ca = jnp.cos(alpha)
    length = probe.link_length_mm
    s0 = jnp.asarray(edges[:-1], jnp.float32)
    s1 = jnp.asarray(edges[1:], jnp.float32)
    a = surf_mm - zj_mm + (length - s0) * sa
    b = surf_mm - zj_mm + (length - s1) * sa

    def jm(m):
        return (_relu_pow(a, m + 1) - _relu_pow(b, m + 1)) / (m + 1)

    j1, j2, j3, j4 = jm(1), jm(2), jm(3), jm(4)
    i1 = j1 / sa
    i3 = j3 / sa
    m1 = (length - s0) * i1 - (a * j1 - j2) / sa**2
    m3 = (length - s0) * i3 - (a * j3 - j4) / sa**2
    e_eff = WINKLER_FACTOR * 3.0e-3 * phantom.shear_modulus_kpa  # N / mm^2
    k_f = e_eff * inv_h  # N / mm^3
    g = ogden_hardening(phantom.ogden_alpha) * inv_h**2
    force = probe.width_mm * jnp.sum(k_f * (i1 + g * i3))
    moment = probe.width_mm * ca * jnp.sum(k_f * (m1 + g * m3))
    lever = moment / jnp.maximum(force, 1e-6)
    contact_len = jnp.sum(jnp.clip((a / sa), 0.0, s1 - s0))
    return force, moment, lever, contact_len


def stop_torque_nm(theta, probe: Probe):
    """The link's mechanical stop (Nm), a smooth one-sided spring."""
    theta_max = jnp.deg2rad(probe.angle_deg - probe.stop_angle_deg)
    eps = STOP_SMOOTHING_RAD
    return STOP_STIFFNESS_NM_PER_RAD * eps * jax.nn.softplus((theta - theta_max) / eps)


def segment_fields(phantom: Phantom, probe: Probe, xj, yj, theta, edges, sign_x):
    """Surface height (mm) and mean 1/thickness (1/mm) over each contact segment.

    The segment's strip is sampled at its centre line and at +-width/3 across the palm.
    ``sign_x`` is +1: the tip points along +x from the joint.
    """
    e = jnp.asarray(edges, jnp.float32)
    sc = 0.5 * (e[:-1] + e[1:])
    alpha = jnp.deg2rad(probe.angle_deg) - theta
    xs = jnp.asarray(xj)[..., None] + sign_x * (probe.link_length_mm - sc) * jnp.cos(alpha)
    ws = jnp.asarray([-1.0, 0.0, 1.0]) * probe.width_mm / 3.0
    x = jnp.broadcast_to(xs[..., :, None], xs.shape + (3,))
    y = jnp.asarray(yj)[..., None, None] + ws
    inv_h = jnp.mean(1.0 / layer_thickness_mm(phantom, x, y), axis=-1)
    surf = jnp.mean(surface_height_mm(phantom.surface, x, y), axis=-1)
    return surf, inv_h


def winkler_pressure_kpa(phantom: Phantom, strain):
    """Foundation pressure (kPa) at a local compressive strain delta / h (the pointwise law
    that ``contact_force`` integrates): c_W 3 mu eps (1 + g eps^2)."""
    e_eff = WINKLER_FACTOR * 3.0 * phantom.shear_modulus_kpa  # kPa
    return e_eff * strain * (1.0 + ogden_hardening(phantom.ogden_alpha) * strain**2)
