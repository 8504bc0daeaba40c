"""The probe's sensors, simulated: the wrist F/T force with white noise and quantisation
(straight-through, so gradients pass), the reported x / y at 50 Hz, and the capacitive
taxels at 20 Hz (the Winkler pressure under each taxel through a saturating response)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .contact import winkler_pressure_kpa
from .phantom import Phantom, layer_thickness_mm, surface_height_mm
from .probe import Probe
from .protocol import Protocol, along_path, travel_mm


def ft_force_n(key, clean_n, probe: Probe):
    """The F/T sensor's z force (N): white noise of sd ``force_noise_n`` and quantisation
    to ``force_resolution_n``; the quantiser passes gradients straight through."""
    noisy = clean_n + probe.force_noise_n * jax.random.normal(key, clean_n.shape)
    q = probe.force_resolution_n
    quant = jnp.round(noisy / q) * q
    return noisy + jax.lax.stop_gradient(quant - noisy)


def reported_positions_mm(key, protocol: Protocol, start_mm):
    """The reported x / y (mm) at 50 Hz: the undeflected tip edge, from ``start_mm``
    (the actual start, (2,)), moving during P3 only, with white noise of sd
    ``position_noise_mm``.

    Returns:
        (x, y), each of shape (n_pos,) on ``protocol.position_time()``.
    """
    t_pos = jnp.asarray(protocol.position_time())
    travel = travel_mm(protocol, t_pos)
    noise = protocol.position_noise_mm * jax.random.normal(key, (2,) + t_pos.shape)
    x, y = along_path(start_mm[0], start_mm[1], travel, protocol.sweep_axis)
    return x + noise[0], y + noise[1]


def taxel_readings(key, phantom: Phantom, probe: Probe, theta, zj, xj, yj):
    """Capacitive taxel readings (full scale 1) at the taxels, for frames (n_frames,).

    Pressure (kPa) = Winkler pressure under the taxel (the same foundation as the force,
    ``winkler_pressure_kpa``); reading = tanh(p / p_sat) plus noise, clipped to [0, 1].

    Args:
        key: PRNG key of the reading noise.
        phantom, probe: the phantom and the probe.
        theta: (n_frames,) joint angle (rad).
        zj, xj, yj: (n_frames,) joint height and position (mm).

    Returns:
        (n_frames, n_taxel) readings.
    """
    alpha = jnp.deg2rad(probe.angle_deg) - theta[:, None]
    s = probe.taxel_s_mm[None, :]
    x = xj[:, None] + (probe.link_length_mm - s) * jnp.cos(alpha)
    y = yj[:, None] + probe.taxel_w_mm[None, :]
    z = zj[:, None] - (probe.link_length_mm - s) * jnp.sin(alpha)
    delta = jnp.maximum(surface_height_mm(phantom.surface, x, y) - z, 0.0)
    inv_h = 1.0 / layer_thickness_mm(phantom, x, y)
    p = winkler_pressure_kpa(phantom, delta * inv_h)
    reading = jnp.tanh(p / probe.taxel_saturation_kpa)
    reading = reading + probe.taxel_noise * jax.random.normal(key, reading.shape)
    return jnp.clip(reading, 0.0, 1.0)
