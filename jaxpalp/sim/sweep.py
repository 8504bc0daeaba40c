"""One sweep of the VLM probe over the phantom: a reduced-order, differentiable simulator.

The model (all of it inside one jitted, vmappable function, ``simulate_raw``):

* **Contact.** The palmar line of the tip link (s = 0 at the tip edge) presses into a
  Winkler foundation whose modulus at a surface point is c_W E / h(x, y), with E = 3 mu
  (incompressible) and h the local silicone thickness above rigid matter (the table, or a
  nodule: ``phantom.layer_thickness_mm``). Pressure hardens with strain as an Ogden solid
  does (``ogden_hardening``). The penetration along the line is linear within each of a
  few contact segments, so the force and the moment about the joint are integrated in
  closed form (``contact_force``) and are smooth (C1) in the joint angle: no quadrature
  ripple that could masquerade as a physical oscillation.
* **Joint.** J theta'' = tau_contact + tau_friction - K theta - c theta' - tau_stop.
* **Viscoelasticity.** A lumped standard linear solid on the contact force: an
  instantaneous response that relaxes by the energy factor beta with time tau, and is
  renewed at rate v / l_contact while the probe slides onto fresh material (baseline drift).
* **Friction.** A LuGre bristle model (pre-sliding displacement, Stribeck weakening of the
  film friction, a random friction texture along the path). Along x (longitudinal) the
  friction acts on the joint through the tip's height under the joint; along y (lateral)
  only through the joint axis' misalignment (the play of the paper's P3). Stick-slip and
  its filtering by the joint (stiffness K, inertia, damping) emerge from this coupling.
* **Protocol.** Approach and indentation (P1, P2) and hold (P4) are solved
  quasi-statically at 100 Hz (Newton on the joint's torque balance) and interpolated to
  10 kHz; the sweeping period P3 is integrated dynamically at 10 kHz (semi-implicit Euler
  inside a nested ``lax.scan``; the phantom's fields along the path are tabulated every
  ``row_steps`` samples and interpolated in between).
* **Sensors.** The wrist F/T force (contact force minus the link's inertial force) with
  white noise and quantisation (straight-through, so gradients pass), x / y at 50 Hz,
  tactile pressure at the taxels (20 Hz) through a saturating capacitive response.

What this simplifies compared with the paper's 2D FE model is listed in README ("What
the simulator simplifies").
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..grid import DIRECTIONS
from ..recording import (
    DEFAULT_TACTILE_FULL_SCALE,
    FORCE_RATE_HZ,
    POSITION_RATE_HZ,
    TACTILE_RATE_HZ,
    SweepRecording,
)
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
#: Typical spacing of the film's wrinkles (mm) and the relative bandwidth of their
#: friction texture.
WRINKLE_SPACING_MM = 1.3
WRINKLE_BANDWIDTH = 0.25
#: Sample step (s) of the quasi-static periods P1, P2, P4.
QUASI_STATIC_RATE_HZ = 100.0
#: Unrolling of the inner 10 kHz scan (fewer loop iterations per row).
INNER_UNROLL = 1
#: Newton steps per quasi-static sample (warm-started from the previous sample).
NEWTON_STEPS = 5


@dataclasses.dataclass(frozen=True)
class Protocol:
    """A sweep protocol (static: it fixes the shapes of the simulated arrays).

    Attributes:
        direction: "lateral" (along +y, palmar contact) or "longitudinal" (along x).
        indentation_mm: commanded indentation (mm): 25 lateral, 4 longitudinal.
        length_mm: sweep length (mm), 120.
        speed_mm_s: sweep speed (mm/s), 30.
        approach_s: duration of P1 (s): from ``approach_mm`` above contact to contact.
        approach_mm: starting height above the surface (mm).
        indent_s: duration of the indentation ramp P2 (s).
        hold_s: duration of the final hold P4 (s).
        tip_trailing: longitudinal only: sweep along -x so the tip trails the joint.
        segment_edges_mm: palmar distances (mm) bounding the contact segments.
        row_steps: 10 kHz samples per tabulated row of the phantom's fields in P3.
        decimation: 10 kHz samples per dynamic integration step in P3 (the joint and
            friction dynamics, tens of Hz, are integrated at 10 kHz / decimation and the
            force is linearly interpolated back to 10 kHz before the sensor noise).
        zero_error_mm: sd of the autonomous zero-indentation detection (mm).
        start_jitter_mm: sd of the start position relative to the command (mm).
        actuator_lag_s: time constant of the z actuator's position loop (s).
        position_noise_mm: sd of the reported x / y (mm).
    """

    direction: str
    indentation_mm: float
    length_mm: float = 120.0
    speed_mm_s: float = 30.0
    approach_s: float = 0.6
    approach_mm: float = 3.0
    indent_s: float = 0.6
    hold_s: float = 1.0
    tip_trailing: bool = True
    segment_edges_mm: tuple[float, ...] = (0.0, 1.0, 2.5, 4.5, 7.0, 10.0, 14.0, 20.0)
    row_steps: int = 20
    decimation: int = 4
    zero_error_mm: float = 0.08
    start_jitter_mm: float = 0.3
    actuator_lag_s: float = 0.12
    position_noise_mm: float = 0.005

    def __post_init__(self):
        if self.direction not in DIRECTIONS:
            raise ValueError(
                f"Protocol.direction: expected one of {DIRECTIONS}, got {self.direction!r}"
            )
        for name in ("indentation_mm", "length_mm", "speed_mm_s", "approach_s",
                     "approach_mm", "indent_s", "hold_s", "actuator_lag_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"Protocol.{name}: expected a finite number > 0, got {v!r}")
        for name in ("zero_error_mm", "start_jitter_mm", "position_noise_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Protocol.{name}: expected a finite number >= 0, got {v!r}")
        e = np.asarray(self.segment_edges_mm, float)
        if e.ndim != 1 or e.size < 2 or e[0] != 0.0 or np.any(np.diff(e) <= 0):
            raise ValueError(
                "Protocol.segment_edges_mm: expected increasing palmar distances starting "
                f"at 0 mm, got {self.segment_edges_mm}"
            )
        if not (isinstance(self.row_steps, int) and self.row_steps >= 1):
            raise ValueError(f"Protocol.row_steps: expected an int >= 1, got {self.row_steps}")
        if not (isinstance(self.decimation, int) and self.decimation >= 1
                and self.row_steps % self.decimation == 0):
            raise ValueError(
                "Protocol.decimation: expected an int >= 1 dividing row_steps = "
                f"{self.row_steps}, got {self.decimation!r}"
            )
        n = self.sweep_s * FORCE_RATE_HZ
        if abs(n - round(n)) > 1e-6 or round(n) % self.row_steps:
            raise ValueError(
                "Protocol.length_mm/speed_mm_s: expected a sweep duration that is a whole "
                f"number of {self.row_steps}-sample rows at 10 kHz, got {self.sweep_s} s"
            )
        for name in ("approach_s", "indent_s", "hold_s"):
            v = getattr(self, name) * QUASI_STATIC_RATE_HZ
            if abs(v - round(v)) > 1e-6:
                raise ValueError(f"Protocol.{name}: expected a multiple of 10 ms, got {v}")

    def replace(self, **changes) -> Protocol:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    # Timing ------------------------------------------------------------------------
    @property
    def sweep_s(self) -> float:
        """Duration of the sweeping period P3 (s)."""
        return self.length_mm / self.speed_mm_s

    @property
    def t_sweep_start_s(self) -> float:
        return self.approach_s + self.indent_s

    @property
    def duration_s(self) -> float:
        return self.t_sweep_start_s + self.sweep_s + self.hold_s

    @property
    def n_pre(self) -> int:
        """Quasi-static samples of P1 + P2 (100 Hz), the last one at the sweep start."""
        return int(round(self.t_sweep_start_s * QUASI_STATIC_RATE_HZ)) + 1

    @property
    def n_hold(self) -> int:
        return int(round(self.hold_s * QUASI_STATIC_RATE_HZ)) + 1

    @property
    def n_sweep(self) -> int:
        """10 kHz samples of P3."""
        return int(round(self.sweep_s * FORCE_RATE_HZ))

    @property
    def n_rows(self) -> int:
        return self.n_sweep // self.row_steps

    @property
    def n_force(self) -> int:
        return int(round(self.duration_s * FORCE_RATE_HZ))

    def force_time(self) -> np.ndarray:
        """Force / indentation timestamps (s), 10 kHz, from the start of P1."""
        return np.arange(self.n_force) / FORCE_RATE_HZ

    def position_time(self) -> np.ndarray:
        """x / y timestamps (s), 50 Hz."""
        n = int(math.floor(self.duration_s * POSITION_RATE_HZ - 1e-9)) + 1
        return np.arange(n) / POSITION_RATE_HZ

    def tactile_time(self) -> np.ndarray:
        """Tactile timestamps (s), 20 Hz."""
        n = int(math.floor(self.duration_s * TACTILE_RATE_HZ - 1e-9)) + 1
        return np.arange(n) / TACTILE_RATE_HZ

    @property
    def sweep_axis(self) -> int:
        """0: the sweep moves along x; 1: along y."""
        return 1 if self.direction == "lateral" else 0

    @property
    def sweep_sign(self) -> float:
        """+1 or -1: the sweep's direction along its axis."""
        if self.direction == "lateral":
            return 1.0
        return -1.0 if self.tip_trailing else 1.0


def lateral_protocol(**overrides) -> Protocol:
    """The paper's lateral sweep: indent 25 mm in 4.6 s, 120 mm along +y at 30 mm/s,
    palmar contact (segments over the whole 40 mm palm)."""
    base = dict(direction="lateral", indentation_mm=25.0, indent_s=4.6,
                segment_edges_mm=(0.0, 1.5, 4.0, 8.0, 13.0, 19.0, 26.0, 33.0, 40.0))
    base.update(overrides)
    return Protocol(**base)


def longitudinal_protocol(**overrides) -> Protocol:
    """The paper's longitudinal sweep: indent 4 mm in 0.6 s (Table 1), 120 mm along x at
    30 mm/s, tip-edge contact (segments over the first 20 mm of the palm)."""
    base = dict(direction="longitudinal", indentation_mm=4.0, indent_s=0.6)
    base.update(overrides)
    return Protocol(**base)


def default_protocol(direction: str, **overrides) -> Protocol:
    """``lateral_protocol`` or ``longitudinal_protocol`` by name."""
    if direction == "lateral":
        return lateral_protocol(**overrides)
    if direction == "longitudinal":
        return longitudinal_protocol(**overrides)
    raise ValueError(f"direction: expected one of {DIRECTIONS}, got {direction!r}")


class RawSweep(NamedTuple):
    """The arrays of one simulated sweep (timestamps come from the ``Protocol``).

    Attributes:
        force_n: (n_force,) wrist z force (N), 10 kHz, with sensor noise.
        indentation_mm: (n_force,) actuator indentation (mm), 10 kHz.
        x_mm, y_mm: (n_pos,) reported probe position (undeflected tip edge) (mm), 50 Hz.
        tactile: (n_frames, n_taxel) taxel readings (full scale 1), 20 Hz.
        clean_force_n: (n_force,) the force before sensor noise and quantisation (N).
        start_mm: (2,) actual start (x, y) of the reported point (mm), after jitter.
    """

    force_n: Float[Array, " n_force"]
    indentation_mm: Float[Array, " n_force"]
    x_mm: Float[Array, " n_pos"]
    y_mm: Float[Array, " n_pos"]
    tactile: Float[Array, "n_frames n_taxel"]
    clean_force_n: Float[Array, " n_force"]
    start_mm: Float[Array, "2"]


# ---------------------------------------------------------------------------------------
# Contact mechanics
# ---------------------------------------------------------------------------------------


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


def _stop_torque_nm(theta, probe: Probe):
    """The link's mechanical stop (Nm), a smooth one-sided spring."""
    theta_max = jnp.deg2rad(probe.angle_deg - probe.stop_angle_deg)
    eps = STOP_SMOOTHING_RAD
    return STOP_STIFFNESS_NM_PER_RAD * eps * jax.nn.softplus((theta - theta_max) / eps)


def _segment_fields(phantom: Phantom, probe: Probe, xj, yj, theta, edges, sign_x):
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


# ---------------------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------------------


def _indentation_pre(protocol: Protocol):
    """Commanded indentation (mm) at the 100 Hz samples of P1 + P2 (numpy, static)."""
    t = np.arange(protocol.n_pre) / QUASI_STATIC_RATE_HZ
    p1 = -protocol.approach_mm * (1.0 - t / protocol.approach_s)
    p2 = protocol.indentation_mm * (t - protocol.approach_s) / protocol.indent_s
    return np.where(t < protocol.approach_s, p1, np.minimum(p2, protocol.indentation_mm))


def _lag(cmd, tau_s, dt_s):
    """First-order lag of a commanded signal (the z actuator's position loop)."""
    a = jnp.exp(-dt_s / tau_s)

    def step(y, u):
        y = a * y + (1.0 - a) * u
        return y, y

    _, y = jax.lax.scan(step, cmd[0], cmd)
    return y


def _quasi_static(theta0, r0, ne0, zj, xj, yj, probe, phantom, edges, dt_s):
    """Quasi-static joint angle along a slow z_j(t) history (P1, P2, P4), at 100 Hz.

    Each sample solves K theta = tau(theta) + tau_stop(theta) by Newton (5 steps from the
    previous angle; ``NEWTON_STEPS``), with the SLS relaxation state carried between samples.

    Returns:
        (theta, force N, final (theta, r, ne)) with theta, force of shape (n,).
    """
    beta = phantom.energy_factor
    tau = phantom.relaxation_time_s

    def step(carry, inp):
        theta, r, ne_prev = carry
        z, x, y = inp
        surf, inv_h = _segment_fields(phantom, probe, x, y, theta, edges, 1.0)
        r_dec = r - dt_s * r / tau

        def residual(th):
            ne, mom, _, _ = contact_force(th, z, surf, inv_h, probe, phantom, edges)
            n_tot = ne + beta * (r_dec - ne_prev)
            ratio = n_tot / jnp.maximum(ne, 1e-6)
            return probe.stiffness * th - 1e-3 * mom * ratio + _stop_torque_nm(th, probe)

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


def _band_noise_1d(key, n, period_steps, rel_bandwidth):
    """Unit-variance Gaussian noise of length n, band-limited around one period (samples).

    The film's wrinkles have a typical spacing: their friction texture is narrow-band.
    """
    w = jax.random.normal(key, (n,))
    f = jnp.fft.rfftfreq(n)
    f0 = 1.0 / period_steps
    gain = jnp.exp(-0.5 * ((f - f0) / (rel_bandwidth * f0)) ** 2)
    x = jnp.fft.irfft(jnp.fft.rfft(w) * gain, n)
    return x / jnp.maximum(jnp.std(x), 1e-6)


def simulate_raw(
    key: PRNGKeyArray,
    phantom: Phantom,
    probe: Probe,
    protocol: Protocol,
    start_mm: Float[Array, "2"],
) -> RawSweep:
    """Simulate one sweep (pure, jit / vmap / grad-able; ``protocol`` is static).

    Args:
        key: PRNG key (zero-detection error, start jitter, friction texture, noise).
        phantom: the phantom (world frame, mm).
        probe: the probe.
        protocol: the sweep protocol (static).
        start_mm: (2,) commanded start (x, y) of the reported point, the undeflected tip
            edge (mm). Lateral sweeps go from there along +y; longitudinal along -x
            (tip trailing) or +x.

    Returns:
        A ``RawSweep``.
    """
    k_zero, k_jit, k_tex, k_noise, k_tac, k_pos = jax.random.split(key, 6)
    dt_qs = 1.0 / QUASI_STATIC_RATE_HZ
    dt = 1.0 / FORCE_RATE_HZ
    dt_dyn = dt * protocol.decimation
    n_sub = protocol.row_steps // protocol.decimation
    edges = protocol.segment_edges_mm
    length = probe.link_length_mm
    alpha0 = jnp.deg2rad(probe.angle_deg)
    axis = protocol.sweep_axis
    sign = protocol.sweep_sign
    speed = protocol.speed_mm_s

    start = jnp.asarray(start_mm, jnp.float32) + protocol.start_jitter_mm * jax.random.normal(
        k_jit, (2,)
    )
    # The joint sits L cos(alpha0) behind the undeflected tip edge along -x.
    xj0 = start[0] - length * jnp.cos(alpha0)
    yj0 = start[1]
    # Zero indentation: the undeflected tip touches the surface, found with an error.
    tip_surface = surface_height_mm(phantom.surface, start[0], start[1])
    z_zero = length * jnp.sin(alpha0) + tip_surface
    z_zero = z_zero - protocol.zero_error_mm * jax.random.normal(k_zero, ())

    # P1 + P2 (quasi-static, 100 Hz).
    ind_pre = _lag(jnp.asarray(_indentation_pre(protocol), jnp.float32),
                   protocol.actuator_lag_s, dt_qs)
    n_pre = protocol.n_pre
    zero = jnp.zeros((), jnp.float32)
    theta_pre, force_pre, (th_a, r_a, ne_a) = _quasi_static(
        zero, zero, zero, z_zero - ind_pre, jnp.full((n_pre,), xj0), jnp.full((n_pre,), yj0),
        probe, phantom, edges, dt_qs,
    )

    # P3 tables: robot pose and phantom fields every row_steps samples (at alpha_eq).
    n_rows = protocol.n_rows
    t_rows_np = np.arange(n_rows + 1) * (protocol.row_steps * dt)
    t_rows = jnp.asarray(t_rows_np, jnp.float32)
    travel = sign * speed * t_rows
    xj_rows = xj0 + (travel if axis == 0 else 0.0 * travel)
    yj_rows = yj0 + (travel if axis == 1 else 0.0 * travel)
    ind_end = ind_pre[-1]
    ind_rows = protocol.indentation_mm - (protocol.indentation_mm - ind_end) * jnp.exp(
        -t_rows / protocol.actuator_lag_s
    )
    zj_rows = z_zero - ind_rows
    surf_rows, invh_rows = _segment_fields(
        phantom, probe, xj_rows, yj_rows, th_a, edges, 1.0
    )
    row_mm = speed * protocol.row_steps * dt
    texture = 1.0 + phantom.friction_texture * _band_noise_1d(
        k_tex, n_rows + 1, WRINKLE_SPACING_MM / row_mm, WRINKLE_BANDWIDTH
    )
    texture = jnp.clip(texture, 0.3, 1.7)

    # Constant dynamic parameters.
    if protocol.direction == "longitudinal":
        eta = 1.0 if protocol.tip_trailing else -1.0
    else:
        eta = jnp.sin(jnp.deg2rad(probe.axis_misalignment_deg))
    mu_s = phantom.friction
    mu_k = phantom.friction * phantom.friction_kinetic_ratio
    vs = phantom.stribeck_velocity_mm_s
    sigma0 = 1.0 / phantom.presliding_mm  # 1/mm: sigma0 z is a friction coefficient
    sigma1 = 1e-5  # s/mm, light bristle damping
    beta = phantom.energy_factor
    tau = phantom.relaxation_time_s
    stiff = probe.stiffness
    damp = probe.damping_nms_per_rad
    inertia = probe.inertia_kg_m2
    m_link = probe.link_mass_kg
    renew_len = probe.width_mm if protocol.direction == "lateral" else None

    def dyn_step(carry, inp):
        theta, omega, z, r, ne_prev = carry
        zj, surf, inv_h, tex = inp
        ne, mom, lever, clen = contact_force(theta, zj, surf, inv_h, probe, phantom, edges)
        lres = renew_len if renew_len is not None else jnp.maximum(clen, 1.0)
        rho = speed / lres
        r = r + (ne - ne_prev) - dt_dyn * (r / tau + rho * (r - ne))
        n_tot = (1.0 - beta) * ne + beta * r
        ratio = n_tot / jnp.maximum(ne, 1e-6)
        alpha = alpha0 - theta
        b_arm = lever * jnp.tan(alpha)  # height of the contact below the joint (mm)
        u = speed - eta * b_arm * omega  # sliding speed along the sweep (mm/s)
        g = tex * (mu_k + (mu_s - mu_k) * jnp.exp(-((u / vs) ** 2)))
        absu = jnp.sqrt(u * u + 1e-4)
        # Bristle state: dz/dt = u - sigma0 |u| z / g, integrated exactly over the step
        # (u frozen): unconditionally stable when a slip makes sigma0 |u| / g large.
        z_ss = g * u / (sigma0 * absu)
        z_new = z_ss + (z - z_ss) * jnp.exp(-dt_dyn * sigma0 * absu / g)
        zdot = (z_new - z) / dt_dyn
        z = z_new
        mu_f = sigma0 * z + sigma1 * zdot
        torque = 1e-3 * (mom * ratio + eta * b_arm * mu_f * n_tot)  # Nm
        acc = (torque - stiff * theta - damp * omega - _stop_torque_nm(theta, probe)) / inertia
        omega = omega + dt_dyn * acc
        theta = theta + dt_dyn * omega
        # Wrist force: contact force minus the link's inertial force (z of its centre).
        zdd_cm = -(0.5 * length) * (jnp.sin(alpha) * omega**2 - jnp.cos(alpha) * acc)
        f_meas = n_tot - m_link * 1e-3 * zdd_cm
        return (theta, omega, z, r, ne), (f_meas, theta)

    def row_step(carry, rows):
        (zj0_, s0_, h0_, t0_), (zj1_, s1_, h1_, t1_) = rows
        w = (jnp.arange(n_sub) / n_sub)[:, None]
        inp = (
            zj0_ + (zj1_ - zj0_) * w[:, 0],
            s0_ + (s1_ - s0_) * w,
            h0_ + (h1_ - h0_) * w,
            t0_ + (t1_ - t0_) * w[:, 0],
        )
        carry, (f, th) = jax.lax.scan(dyn_step, carry, inp, unroll=INNER_UNROLL)
        return carry, (f, th[0])

    rows_a = (zj_rows[:-1], surf_rows[:-1], invh_rows[:-1], texture[:-1])
    rows_b = (zj_rows[1:], surf_rows[1:], invh_rows[1:], texture[1:])
    carry0 = (th_a, jnp.zeros(()), jnp.zeros(()), r_a, ne_a)
    (th_b, _, _, r_b, ne_b), (f_sweep, th_rows) = jax.lax.scan(row_step, carry0, (rows_a, rows_b))
    f_dyn = f_sweep.reshape(-1)
    # Back to 10 kHz: linear interpolation between dynamic steps.
    f_next = jnp.concatenate([f_dyn[1:], f_dyn[-1:]])
    frac = jnp.arange(protocol.decimation) / protocol.decimation
    f_sweep = (f_dyn[:, None] + (f_next - f_dyn)[:, None] * frac[None, :]).reshape(-1)

    # P4 hold (quasi-static) at the final pose.
    n_hold = protocol.n_hold
    t_hold_np = np.arange(n_hold) * dt_qs + protocol.sweep_s
    t_hold = jnp.asarray(t_hold_np, jnp.float32)
    ind_hold = protocol.indentation_mm - (protocol.indentation_mm - ind_end) * jnp.exp(
        -t_hold / protocol.actuator_lag_s
    )
    theta_hold, force_hold, _ = _quasi_static(
        th_b, r_b, ne_b, z_zero - ind_hold, jnp.full((n_hold,), xj_rows[-1]),
        jnp.full((n_hold,), yj_rows[-1]), probe, phantom, edges, dt_qs,
    )

    # Assemble the 10 kHz force and indentation.
    t_force = protocol.force_time()
    t3 = protocol.t_sweep_start_s
    n3 = int(round(t3 * FORCE_RATE_HZ))
    n4 = n3 + protocol.n_sweep
    t_pre = np.arange(n_pre) * dt_qs
    f_pre = jnp.interp(jnp.asarray(t_force[:n3]), jnp.asarray(t_pre), force_pre)
    f_hold = jnp.interp(jnp.asarray(t_force[n4:] - t3), jnp.asarray(t_hold_np), force_hold)
    clean = jnp.concatenate([f_pre, f_sweep, f_hold])
    ind_pre_f = jnp.interp(jnp.asarray(t_force[:n3]), jnp.asarray(t_pre), ind_pre)
    t_after = jnp.asarray(t_force[n3:] - t3)
    ind_after = protocol.indentation_mm - (protocol.indentation_mm - ind_end) * jnp.exp(
        -t_after / protocol.actuator_lag_s
    )
    indentation = jnp.concatenate([ind_pre_f, ind_after])
    noisy = clean + probe.force_noise_n * jax.random.normal(k_noise, clean.shape)
    q = probe.force_resolution_n
    quant = jnp.round(noisy / q) * q
    force = noisy + jax.lax.stop_gradient(quant - noisy)

    # Positions (50 Hz): the undeflected tip edge, moving during P3 only.
    t_pos = jnp.asarray(protocol.position_time())
    travel_p = sign * speed * jnp.clip(t_pos - t3, 0.0, protocol.sweep_s)
    pos_noise = protocol.position_noise_mm * jax.random.normal(k_pos, (2,) + t_pos.shape)
    x_pos = start[0] + (travel_p if axis == 0 else 0.0 * travel_p) + pos_noise[0]
    y_pos = start[1] + (travel_p if axis == 1 else 0.0 * travel_p) + pos_noise[1]

    # Tactile (20 Hz): pressure at the taxels from the joint angle at each frame.
    t_tac = protocol.tactile_time()
    th_all = jnp.concatenate([theta_pre, th_rows, theta_hold])
    t_all = np.concatenate([t_pre, t3 + t_rows_np[:-1], t3 + t_hold_np])
    th_tac = jnp.interp(jnp.asarray(t_tac), jnp.asarray(t_all), th_all)
    ind_tac = jnp.interp(jnp.asarray(t_tac), jnp.asarray(t_force), indentation)
    travel_t = sign * speed * jnp.clip(jnp.asarray(t_tac) - t3, 0.0, protocol.sweep_s)
    xj_t = xj0 + (travel_t if axis == 0 else 0.0 * travel_t)
    yj_t = yj0 + (travel_t if axis == 1 else 0.0 * travel_t)
    tactile = _taxel_readings(
        k_tac, phantom, probe, th_tac, z_zero - ind_tac, xj_t, yj_t
    )
    return RawSweep(force, indentation, x_pos, y_pos, tactile, clean, start)


def _taxel_readings(key, phantom, probe, theta, zj, xj, yj):
    """Capacitive taxel readings (full scale 1) at the taxels, for frames (n_frames,).

    Pressure (kPa) = Winkler pressure under the taxel (the same foundation as the force);
    reading = tanh(p / p_sat) plus noise, clipped to [0, 1].
    """
    alpha = jnp.deg2rad(probe.angle_deg) - theta[:, None]
    s = probe.taxel_s_mm[None, :]
    x = xj[:, None] + (probe.link_length_mm - s) * jnp.cos(alpha)
    y = yj[:, None] + probe.taxel_w_mm[None, :]
    z = zj[:, None] - (probe.link_length_mm - s) * jnp.sin(alpha)
    delta = jnp.maximum(surface_height_mm(phantom.surface, x, y) - z, 0.0)
    inv_h = 1.0 / layer_thickness_mm(phantom, x, y)
    eps = delta * inv_h
    e_eff = WINKLER_FACTOR * 3.0 * phantom.shear_modulus_kpa  # kPa
    p = e_eff * eps * (1.0 + ogden_hardening(phantom.ogden_alpha) * eps**2)
    reading = jnp.tanh(p / probe.taxel_saturation_kpa)
    reading = reading + probe.taxel_noise * jax.random.normal(key, reading.shape)
    return jnp.clip(reading, 0.0, 1.0)


def simulate_sweep(
    key: PRNGKeyArray,
    phantom: Phantom,
    probe: Probe,
    protocol: Protocol,
    start_mm=(0.0, 0.0),
    *,
    tissue_id: str = "sim-ecoflex-00-10",
    **extra,
) -> SweepRecording:
    """Simulate one sweep and return it as a validated ``SweepRecording``.

    The single-sweep entry point (the simulated rig calls it with a hidden nodule and a
    commanded start). The arrays come from ``simulate_raw`` (jitted per protocol).

    Args:
        key: PRNG key.
        phantom, probe, protocol: what to simulate.
        start_mm: commanded start (x, y) of the undeflected tip edge (mm).
        tissue_id: the recording's tissue id.
        **extra: further metadata for the recording's ``extra``.

    Returns:
        The ``SweepRecording`` (force, indentation, x, y, tactile and taxel layout).
    """
    start = np.asarray(start_mm, np.float64)
    if start.shape != (2,) or not np.all(np.isfinite(start)):
        raise ValueError(f"start_mm: expected 2 finite numbers (x, y) in mm, got {start_mm!r}")
    raw = _simulate_jit(key, phantom, probe, protocol, jnp.asarray(start, jnp.float32))
    return to_recording(raw, probe, protocol, start, tissue_id=tissue_id, **extra)


def to_recording(raw: RawSweep, probe: Probe, protocol: Protocol, start_mm,
                 *, tissue_id: str = "sim-ecoflex-00-10", **extra) -> SweepRecording:
    """Wrap one (unbatched) ``RawSweep`` as a ``SweepRecording``."""
    raw = jax.tree.map(np.asarray, raw)
    return SweepRecording.from_arrays(
        direction=protocol.direction,
        stiffness=round(float(probe.stiffness), 6),  # float32 0.65 is 0.64999998
        force_time=protocol.force_time(),
        force=raw.force_n.astype(np.float64),
        indentation=raw.indentation_mm.astype(np.float64),
        position_time=protocol.position_time(),
        x=raw.x_mm.astype(np.float64),
        y=raw.y_mm.astype(np.float64),
        tactile_time=protocol.tactile_time(),
        tactile=raw.tactile.astype(np.float64),
        taxel_positions=probe.taxel_positions_mm,
        commanded_start_mm=tuple(float(v) for v in np.asarray(start_mm)),
        commanded_length_mm=protocol.length_mm,
        commanded_speed_mm_per_s=protocol.speed_mm_s,
        commanded_indentation_mm=protocol.indentation_mm,
        tissue_id=tissue_id,
        tactile_full_scale=DEFAULT_TACTILE_FULL_SCALE,
        extra=dict(simulated=1, **extra) if extra else dict(simulated=1),
    )


_simulate_jit = jax.jit(simulate_raw, static_argnums=(3,))
