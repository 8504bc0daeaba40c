"""The joint's two solvers: quasi-static Newton for the slow periods, a dynamic scan for
the sweep.

* **Joint.** J theta'' = tau_contact + tau_friction - K theta - c theta' - tau_stop.
* **Viscoelasticity.** A lumped standard linear solid on the contact force: an
  instantaneous response that relaxes by the energy factor beta with time tau, and is
  renewed at rate v / l_contact while the probe slides onto fresh material (baseline drift).
* **Friction.** A LuGre bristle model (pre-sliding displacement, Stribeck weakening of the
  film friction, a random friction texture along the path). Along x (longitudinal) the
  friction acts on the joint through the tip's height under the joint; along y (lateral)
  only through the joint axis' misalignment (the play of the paper's P3). Stick-slip and
  its filtering by the joint (stiffness K, inertia, damping) emerge from this coupling.
* **Solvers.** Approach and indentation (P1, P2) and hold (P4) are solved quasi-statically
  at 100 Hz (``quasi_static``: Newton on the joint's torque balance). The sweeping period
  P3 is integrated dynamically (``dynamic_sweep``: semi-implicit Euler inside a nested
  ``lax.scan``) at 10 kHz / ``Protocol.decimation`` (2.5 kHz with the default decimation
  4), and its force is interpolated linearly back to 10 kHz; the phantom's fields along the
  path are tabulated every ``Protocol.row_steps`` 10 kHz samples (``sweep_tables``) and
  interpolated in between.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..recording import FORCE_RATE_HZ
from .contact import contact_force, segment_fields, stop_torque_nm
from .phantom import Phantom
from .probe import Probe
from .protocol import Protocol, along_path, lagged_indentation_mm

#: Typical spacing of the film's wrinkles (mm) and the relative bandwidth of their
#: friction texture.
WRINKLE_SPACING_MM = 1.3
WRINKLE_BANDWIDTH = 0.25
#: Unrolling of the inner scan over one row's dynamic steps (fewer loop iterations).
INNER_UNROLL = 1
#: Newton steps per quasi-static sample (warm-started from the previous sample).
NEWTON_STEPS = 5


# ---------------------------------------------------------------------------------------
# Quasi-static periods P1, P2, P4
# ---------------------------------------------------------------------------------------


def quasi_static(theta0, r0, ne0, zj, xj, yj, probe, phantom, edges, dt_s):
    """Quasi-static joint angle along a slow z_j(t) history (P1, P2, P4), at 100 Hz.

    Each sample solves K theta = tau(theta) + tau_stop(theta) by Newton (5 steps from the
    previous angle; ``NEWTON_STEPS``), with the SLS relaxation state carried between samples.

    Args:
        theta0, r0, ne0: initial joint angle (rad), SLS relaxation state (N) and elastic
            contact force (N).
        zj, xj, yj: (n,) joint height and position (mm) at the samples.
        probe, phantom: the probe and the phantom.
        edges: palmar segment boundaries (mm), static.
        dt_s: sample step (s).

    Returns:
        (theta, force N, final (theta, r, ne)) with theta, force of shape (n,).
    """
    beta = phantom.energy_factor
    tau = phantom.relaxation_time_s

    def step(carry, inp):
        theta, r, ne_prev = carry
        z, x, y = inp
        surf, inv_h = segment_fields(phantom, probe, x, y, theta, edges, 1.0)
        r_dec = r - dt_s * r / tau

        def residual(th):
            ne, mom, _, _ = contact_force(th, z, surf, inv_h, probe, phantom, edges)
            n_tot = ne + beta * (r_dec - ne_prev)
            ratio = n_tot / jnp.maximum(ne, 1e-6)
            return probe.stiffness * th - 1e-3 * mom * ratio + stop_torque_nm(th, probe)

        def newton(_, th):
            f, df = jax.jvp(residual, (th,), (jnp.ones_like(th),))
            return jnp.maximum(th - f / jnp.maximum(df, 1e-3), 0.0)

        th = jax.lax.fori_loop(0, NEWTON_STEPS, newton, theta)
        ne, _, _, _ = contact_force(th, z, surf, inv_h, probe, phantom, edges)
        r_new = r_dec + (ne - ne_prev)
        force = (1.0 - beta) * ne + beta * r_new
        return (th, r_new, ne), (th, force)

    final, (theta, force) = jax.lax.scan(step, (theta0, r0, ne0), (zj, xj, yj))
    return theta, force, final


# ---------------------------------------------------------------------------------------
# The sweeping period P3: tables along the path
# ---------------------------------------------------------------------------------------


def band_noise_1d(key, n, period_steps, rel_bandwidth):
    """Unit-variance Gaussian noise of length n, band-limited around one period (samples).

    The film's wrinkles have a typical spacing: their friction texture is narrow-band.
    """
    w = jax.random.normal(key, (n,))
    f = jnp.fft.rfftfreq(n)
    f0 = 1.0 / period_steps
    gain = jnp.exp(-0.5 * ((f - f0) / (rel_bandwidth * f0)) ** 2)
    x = jnp.fft.irfft(jnp.fft.rfft(w) * gain, n)
    return x / jnp.maximum(jnp.std(x), 1e-6)


class SweepTables(NamedTuple):
    """P3's inputs every ``row_steps`` 10 kHz samples (n_rows + 1 rows, both ends).

    Attributes:
        t_s: (n_rows + 1,) row times (s) from the start of P3 (numpy, static).
        xj_mm, yj_mm, zj_mm: (n_rows + 1,) joint position and height (mm).
        surf_mm, inv_h: (n_rows + 1, n_seg) surface height (mm) and 1 / local thickness
            (1/mm) at the contact segments.
        texture: (n_rows + 1,) friction texture factor (1 = the film's mean friction).
    """

    t_s: np.ndarray
    xj_mm: Float[Array, " n_rows1"]
    yj_mm: Float[Array, " n_rows1"]
    zj_mm: Float[Array, " n_rows1"]
    surf_mm: Float[Array, "n_rows1 n_seg"]
    inv_h: Float[Array, "n_rows1 n_seg"]
    texture: Float[Array, " n_rows1"]


def sweep_tables(key, phantom: Phantom, probe: Probe, protocol: Protocol, xj0, yj0, z_zero,
                 ind_start_mm, theta) -> SweepTables:
    """Tabulate P3: the robot's path, the actuator's indentation and the phantom's fields.

    The fields are sampled at the joint angle ``theta`` where P3 starts (the deflection
    changes the contact point by much less than a row).

    Args:
        key: PRNG key of the friction texture.
        phantom, probe, protocol: what is simulated.
        xj0, yj0: joint position (mm) at the start of P3.
        z_zero: joint height (mm) at zero indentation.
        ind_start_mm: actual indentation (mm) at the start of P3.
        theta: joint angle (rad) at the start of P3.
    """
    dt = 1.0 / FORCE_RATE_HZ
    speed = protocol.speed_mm_s
    n_rows = protocol.n_rows
    t_rows_np = np.arange(n_rows + 1) * (protocol.row_steps * dt)
    t_rows = jnp.asarray(t_rows_np, jnp.float32)
    travel = protocol.sweep_sign * speed * t_rows
    xj_rows, yj_rows = along_path(xj0, yj0, travel, protocol.sweep_axis)
    zj_rows = z_zero - lagged_indentation_mm(protocol, ind_start_mm, t_rows)
    surf_rows, invh_rows = segment_fields(
        phantom, probe, xj_rows, yj_rows, theta, protocol.segment_edges_mm, 1.0
    )
    row_mm = speed * protocol.row_steps * dt
    texture = 1.0 + phantom.friction_texture * band_noise_1d(
        key, n_rows + 1, WRINKLE_SPACING_MM / row_mm, WRINKLE_BANDWIDTH
    )
    texture = jnp.clip(texture, 0.3, 1.7)
    return SweepTables(t_rows_np, xj_rows, yj_rows, zj_rows, surf_rows, invh_rows, texture)


# ---------------------------------------------------------------------------------------
# The sweeping period P3: the dynamic scan
# ---------------------------------------------------------------------------------------


class _Dynamics(NamedTuple):
    """The constants of one dynamic sweep (traced leaves or Python floats)."""

    dt_s: float  # dynamic step (s)
    eta: object  # how friction along the sweep loads the joint (1, -1 or sin(misalign))
    mu_s: object  # static friction coefficient
    mu_k: object  # kinetic friction coefficient
    vs: object  # Stribeck velocity (mm/s)
    sigma0: object  # bristle stiffness (1/mm): sigma0 z is a friction coefficient
    sigma1: float  # bristle damping (s/mm)
    renew_len: object  # contact length renewed by sliding (mm); None: the contact length
    alpha0: object  # undeflected link angle (rad)


def _dynamics(phantom: Phantom, probe: Probe, protocol: Protocol) -> _Dynamics:
    if protocol.direction == "longitudinal":
        eta = 1.0 if protocol.tip_trailing else -1.0
    else:
        eta = jnp.sin(jnp.deg2rad(probe.axis_misalignment_deg))
    return _Dynamics(
        dt_s=(1.0 / FORCE_RATE_HZ) * protocol.decimation,
        eta=eta,
        mu_s=phantom.friction,
        mu_k=phantom.friction * phantom.friction_kinetic_ratio,
        vs=phantom.stribeck_velocity_mm_s,
        sigma0=1.0 / phantom.presliding_mm,
        sigma1=1e-5,  # light bristle damping
        renew_len=probe.width_mm if protocol.direction == "lateral" else None,
        alpha0=jnp.deg2rad(probe.angle_deg),
    )


def _bristle_step(z, u, g, c: _Dynamics):
    """LuGre bristle state and friction coefficient after one step at sliding speed u.

    dz/dt = u - sigma0 |u| z / g, integrated exactly over the step (u frozen):
    unconditionally stable when a slip makes sigma0 |u| / g large.
    """
    absu = jnp.sqrt(u * u + 1e-4)
    z_ss = g * u / (c.sigma0 * absu)
    z_new = z_ss + (z - z_ss) * jnp.exp(-c.dt_s * c.sigma0 * absu / g)
    zdot = (z_new - z) / c.dt_s
    return z_new, c.sigma0 * z_new + c.sigma1 * zdot


def _dynamic_step(carry, inp, c: _Dynamics, phantom: Phantom, probe: Probe,
                  protocol: Protocol):
    """One semi-implicit Euler step of the joint, the SLS state and the bristles.

    carry: (theta rad, omega rad/s, bristle z mm, SLS state r N, elastic force ne N);
    inp: (joint height mm, surface heights mm, 1/thickness 1/mm, texture).
    Returns the carry and (wrist force N, theta rad).
    """
    theta, omega, z, r, ne_prev = carry
    zj, surf, inv_h, tex = inp
    speed = protocol.speed_mm_s
    ne, mom, lever, clen = contact_force(theta, zj, surf, inv_h, probe, phantom,
                                         protocol.segment_edges_mm)
    lres = c.renew_len if c.renew_len is not None else jnp.maximum(clen, 1.0)
    rho = speed / lres
    beta = phantom.energy_factor
    r = r + (ne - ne_prev) - c.dt_s * (r / phantom.relaxation_time_s + rho * (r - ne))
    n_tot = (1.0 - beta) * ne + beta * r
    ratio = n_tot / jnp.maximum(ne, 1e-6)
    alpha = c.alpha0 - theta
    b_arm = lever * jnp.tan(alpha)  # height of the contact below the joint (mm)
    u = speed - c.eta * b_arm * omega  # sliding speed along the sweep (mm/s)
    g = tex * (c.mu_k + (c.mu_s - c.mu_k) * jnp.exp(-((u / c.vs) ** 2)))
    z, mu_f = _bristle_step(z, u, g, c)
    torque = 1e-3 * (mom * ratio + c.eta * b_arm * mu_f * n_tot)  # Nm
    acc = (torque - probe.stiffness * theta - probe.damping_nms_per_rad * omega
           - stop_torque_nm(theta, probe)) / probe.inertia_kg_m2
    omega = omega + c.dt_s * acc
    theta = theta + c.dt_s * omega
    # Wrist force: contact force minus the link's inertial force (z of its centre).
    zdd_cm = -(0.5 * probe.link_length_mm) * (jnp.sin(alpha) * omega**2
                                              - jnp.cos(alpha) * acc)
    f_meas = n_tot - probe.link_mass_kg * 1e-3 * zdd_cm
    return (theta, omega, z, r, ne), (f_meas, theta)


def _to_force_rate(f_dyn, decimation: int):
    """Back to 10 kHz: linear interpolation between dynamic steps (the last one held)."""
    f_next = jnp.concatenate([f_dyn[1:], f_dyn[-1:]])
    frac = jnp.arange(decimation) / decimation
    return (f_dyn[:, None] + (f_next - f_dyn)[:, None] * frac[None, :]).reshape(-1)


def dynamic_sweep(tables: SweepTables, theta0, r0, ne0, phantom: Phantom, probe: Probe,
                  protocol: Protocol):
    """Integrate P3 at 10 kHz / ``decimation`` and return its force at 10 kHz.

    The outer scan runs over the rows of ``tables``, the inner one over a row's
    ``row_steps / decimation`` dynamic steps with the row's inputs interpolated linearly.

    Args:
        tables: P3's inputs (``sweep_tables``).
        theta0, r0, ne0: joint angle (rad), SLS state (N) and elastic force (N) at the
            start of P3 (the end of P2); the joint starts at rest, the bristles relaxed.
        phantom, probe, protocol: what is simulated.

    Returns:
        (force N of shape (n_sweep,) at 10 kHz, theta rad at the start of each row
        (n_rows,), final (theta, r, ne)).
    """
    c = _dynamics(phantom, probe, protocol)
    n_sub = protocol.row_steps // protocol.decimation
    step = functools.partial(_dynamic_step, c=c, phantom=phantom, probe=probe,
                             protocol=protocol)

    def row_step(carry, rows):
        (zj0_, s0_, h0_, t0_), (zj1_, s1_, h1_, t1_) = rows
        w = (jnp.arange(n_sub) / n_sub)[:, None]
        inp = (
            zj0_ + (zj1_ - zj0_) * w[:, 0],
            s0_ + (s1_ - s0_) * w,
            h0_ + (h1_ - h0_) * w,
            t0_ + (t1_ - t0_) * w[:, 0],
        )
        carry, (f, th) = jax.lax.scan(step, carry, inp, unroll=INNER_UNROLL)
        return carry, (f, th[0])

    tb = (tables.zj_mm, tables.surf_mm, tables.inv_h, tables.texture)
    rows_a = tuple(a[:-1] for a in tb)
    rows_b = tuple(a[1:] for a in tb)
    carry0 = (theta0, jnp.zeros(()), jnp.zeros(()), r0, ne0)
    (th_b, _, _, r_b, ne_b), (f_rows, th_rows) = jax.lax.scan(row_step, carry0,
                                                              (rows_a, rows_b))
    return _to_force_rate(f_rows.reshape(-1), protocol.decimation), th_rows, (th_b, r_b, ne_b)
