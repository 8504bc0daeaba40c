"""One sweep of the VLM probe over the phantom: a reduced-order, differentiable simulator.

The model, all of it inside one jitted, vmappable function (``simulate_raw``), is composed
of one module per concern:

* ``protocol``: the sweep's periods (P1 approach, P2 indentation, P3 sweep, P4 hold), the
  z actuator's lag and the robot's path;
* ``contact``: the palmar line on a Winkler foundation with Ogden hardening, in closed
  form, and the link's mechanical stop;
* ``dynamics``: the joint with the SLS relaxation and LuGre friction; P1, P2 and P4 are
  solved quasi-statically at 100 Hz (Newton on the torque balance) and interpolated to
  10 kHz; P3 is integrated dynamically at 10 kHz / ``Protocol.decimation`` (2.5 kHz with
  the default decimation 4; semi-implicit Euler inside a nested ``lax.scan``, the
  phantom's fields tabulated every ``row_steps`` 10 kHz samples) and its force is
  interpolated linearly to 10 kHz;
* ``sensors``: the wrist F/T force (contact force minus the link's inertial force) with
  white noise and quantisation (straight-through, so gradients pass), x / y at 50 Hz,
  tactile pressure at the taxels (20 Hz) through a saturating capacitive response.

``simulate_raw`` runs those in named phases (placing the probe, approach and indentation,
sweep, hold, the 10 kHz streams, the sensors); ``simulate_sweep`` wraps one sweep as a
``SweepRecording``. What this simplifies compared with the paper's 2D FE model is listed
in docs/guide.md ("The simulator and the calibration campaign").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..recording import DEFAULT_TACTILE_FULL_SCALE, FORCE_RATE_HZ, SweepRecording
from .dynamics import (
    SweepTables,
    dynamic_sweep,
    quasi_static,
    sweep_tables,
)
from .phantom import Phantom, surface_height_mm
from .probe import Probe
from .protocol import (
    QUASI_STATIC_RATE_HZ,
    Protocol,
    actuator_lag,
    along_path,
    indentation_command_pre,
    lagged_indentation_mm,
    travel_mm,
)
from .sensors import ft_force_n, reported_positions_mm, taxel_readings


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


class _Placement(NamedTuple):
    """Where the sweep starts: the actual start of the reported point (mm, (2,)), the
    joint's (x, y) there (mm), and the joint height (mm) the rig takes as zero indentation."""

    start: Float[Array, "2"]
    xj0: Float[Array, ""]
    yj0: Float[Array, ""]
    z_zero: Float[Array, ""]


class _Period(NamedTuple):
    """A quasi-static period's 100 Hz history: times (s, numpy; from the start of P1 for
    P1 + P2, from the start of P3 for P4), joint angle (rad), force (N), and the final
    (theta, SLS state r, elastic force ne) carried into the next period."""

    t_s: np.ndarray
    theta: Float[Array, " n"]
    force: Float[Array, " n"]
    final: tuple


# ---------------------------------------------------------------------------------------
# The phases of simulate_raw
# ---------------------------------------------------------------------------------------


def _place_probe(k_zero, k_jit, phantom: Phantom, probe: Probe, protocol: Protocol,
                 start_mm) -> _Placement:
    """Jitter the commanded start and detect the zero indentation (with its error).

    The joint sits L cos(alpha0) behind the undeflected tip edge along -x; at zero
    indentation the undeflected tip touches the surface, found with an error of sd
    ``zero_error_mm``, at the start or ``protocol.zero_along_mm`` along the sweep.
    """
    length = probe.link_length_mm
    alpha0 = jnp.deg2rad(probe.angle_deg)
    start = jnp.asarray(start_mm, jnp.float32) + protocol.start_jitter_mm * jax.random.normal(
        k_jit, (2,)
    )
    xj0 = start[0] - length * jnp.cos(alpha0)
    zx, zy = along_path(start[0], start[1], protocol.sweep_sign * protocol.zero_along_mm,
                        protocol.sweep_axis)
    tip_surface = surface_height_mm(phantom.surface, zx, zy)
    z_zero = length * jnp.sin(alpha0) + tip_surface
    z_zero = z_zero - protocol.zero_error_mm * jax.random.normal(k_zero, ())
    return _Placement(start, xj0, start[1], z_zero)


def _approach_and_indent(place: _Placement, phantom: Phantom, probe: Probe,
                         protocol: Protocol):
    """P1 + P2, quasi-static at 100 Hz: the lagged indentation (mm) and the period."""
    dt_qs = 1.0 / QUASI_STATIC_RATE_HZ
    ind_pre = actuator_lag(jnp.asarray(indentation_command_pre(protocol), jnp.float32),
                           protocol.actuator_lag_s, dt_qs)
    n_pre = protocol.n_pre
    zero = jnp.zeros((), jnp.float32)
    theta, force, final = quasi_static(
        zero, zero, zero, place.z_zero - ind_pre, jnp.full((n_pre,), place.xj0),
        jnp.full((n_pre,), place.yj0), probe, phantom, protocol.segment_edges_mm, dt_qs,
    )
    return ind_pre, _Period(np.arange(n_pre) * dt_qs, theta, force, final)


def _hold(place: _Placement, tables: SweepTables, ind_start_mm, state, phantom: Phantom,
          probe: Probe, protocol: Protocol) -> _Period:
    """P4, quasi-static at 100 Hz at the sweep's final pose, from the state P3 ends in."""
    dt_qs = 1.0 / QUASI_STATIC_RATE_HZ
    n_hold = protocol.n_hold
    t_hold_np = np.arange(n_hold) * dt_qs + protocol.sweep_s
    t_hold = jnp.asarray(t_hold_np, jnp.float32)
    ind_hold = lagged_indentation_mm(protocol, ind_start_mm, t_hold)
    theta, force, final = quasi_static(
        *state, place.z_zero - ind_hold, jnp.full((n_hold,), tables.xj_mm[-1]),
        jnp.full((n_hold,), tables.yj_mm[-1]), probe, phantom, protocol.segment_edges_mm,
        dt_qs,
    )
    return _Period(t_hold_np, theta, force, final)


def _force_rate_streams(protocol: Protocol, pre: _Period, ind_pre, f_sweep, hold: _Period,
                        ind_start_mm):
    """The clean force (N) and the indentation (mm) on the 10 kHz clock, P1 to P4.

    P1, P2 and P4 are interpolated from their 100 Hz histories; P3's force is already at
    10 kHz; the indentation after P2 is the actuator's closed-form lag.
    """
    t_force = protocol.force_time()
    t3 = protocol.t_sweep_start_s
    n3 = int(round(t3 * FORCE_RATE_HZ))
    n4 = n3 + protocol.n_sweep
    f_pre = jnp.interp(jnp.asarray(t_force[:n3]), jnp.asarray(pre.t_s), pre.force)
    f_hold = jnp.interp(jnp.asarray(t_force[n4:] - t3), jnp.asarray(hold.t_s), hold.force)
    clean = jnp.concatenate([f_pre, f_sweep, f_hold])
    ind_pre_f = jnp.interp(jnp.asarray(t_force[:n3]), jnp.asarray(pre.t_s), ind_pre)
    ind_after = lagged_indentation_mm(protocol, ind_start_mm, jnp.asarray(t_force[n3:] - t3))
    return clean, jnp.concatenate([ind_pre_f, ind_after])


def _tactile(key, place: _Placement, pre: _Period, tables: SweepTables, th_rows,
             hold: _Period, indentation, phantom: Phantom, probe: Probe, protocol: Protocol):
    """Tactile frames (20 Hz): pressure at the taxels from the joint angle and the joint's
    pose at each frame (both interpolated from the simulated histories)."""
    t_tac = protocol.tactile_time()
    t3 = protocol.t_sweep_start_s
    th_all = jnp.concatenate([pre.theta, th_rows, hold.theta])
    t_all = np.concatenate([pre.t_s, t3 + tables.t_s[:-1], t3 + hold.t_s])
    th_tac = jnp.interp(jnp.asarray(t_tac), jnp.asarray(t_all), th_all)
    ind_tac = jnp.interp(jnp.asarray(t_tac), jnp.asarray(protocol.force_time()), indentation)
    travel = travel_mm(protocol, jnp.asarray(t_tac))
    xj_t, yj_t = along_path(place.xj0, place.yj0, travel, protocol.sweep_axis)
    return taxel_readings(key, phantom, probe, th_tac, place.z_zero - ind_tac, xj_t, yj_t)


# ---------------------------------------------------------------------------------------
# The simulator
# ---------------------------------------------------------------------------------------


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
    place = _place_probe(k_zero, k_jit, phantom, probe, protocol, start_mm)
    ind_pre, pre = _approach_and_indent(place, phantom, probe, protocol)
    th_a, r_a, ne_a = pre.final
    ind_end = ind_pre[-1]
    tables = sweep_tables(k_tex, phantom, probe, protocol, place.xj0, place.yj0,
                          place.z_zero, ind_end, th_a)
    f_sweep, th_rows, state_b = dynamic_sweep(tables, th_a, r_a, ne_a, phantom, probe,
                                              protocol)
    hold = _hold(place, tables, ind_end, state_b, phantom, probe, protocol)
    clean, indentation = _force_rate_streams(protocol, pre, ind_pre, f_sweep, hold, ind_end)
    x_pos, y_pos = reported_positions_mm(k_pos, protocol, place.start)
    tactile = _tactile(k_tac, place, pre, tables, th_rows, hold, indentation, phantom, probe,
                       protocol)
    return RawSweep(ft_force_n(k_noise, clean, probe), indentation, x_pos, y_pos, tactile,
                    clean, place.start)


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
