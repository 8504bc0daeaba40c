"""The "table" model's recordings: a prominence rendered into a sweep's streams.

:class:`hw.simrig.SimRig` with ``model="table"`` draws a prominence (N) from the sensor
table the controller uses; :func:`render_recording` turns it into a
:class:`jaxpalp.recording.SweepRecording` on the paper's timeline (approach, indentation,
sweep, hold; :func:`jaxpalp.sim.default_protocol`'s sampling): a relaxing contact force
ramped in by the indentation with a peak of that prominence where the probe's reported
point passes the nodule's y (lateral) or x (longitudinal), force noise and
quantisation, the reported point's path with 5 um noise, and tactile readings with a
bump under the taxels near the nodule. The constants are chosen to resemble
:mod:`jaxpalp.sim`'s sweeps (measured there: lateral baseline ~4.6 N at 0.68 Nm/rad,
~6.1 N at 0.94; longitudinal ~0.35 N / 0.40 N).
"""

from __future__ import annotations

import numpy as np

from jaxpalp.recording import DEFAULT_TACTILE_FULL_SCALE, SWEEP_DEFAULTS, SweepRecording

from .rig import SweepCommand

#: Baseline normal force (N) at 0.68 Nm/rad and the paper's indentation, per direction.
BASE_FORCE_N = {"lateral": 4.6, "longitudinal": 0.35}
_RELAX_FRACTION = 0.08  # drift of the baseline over the sweep (SLS relaxation)
_RELAX_TIME_S = 2.3
_PEAK_WIDTH_MM = 3.0  # sd of the force peak along the sweep (mm)
_FORCE_NOISE_N = 0.006
_FORCE_RESOLUTION_N = 1.0 / 160.0
_POSITION_NOISE_MM = 0.005
_TACTILE_WIDTH_MM = 7.0
_TACTILE_CONTACT = {"lateral": 0.15, "longitudinal": 0.0}
_TACTILE_NOISE = 0.004


def render_recording(proto, command: SweepCommand, prominence: float,
                     nodule_xy_mm: tuple[float, float] | None, rng: np.random.Generator,
                     tissue_id: str) -> SweepRecording:
    """A table-model recording of one sweep.

    Args:
        proto: the sweep's :class:`jaxpalp.sim.Protocol` (timeline and sampling).
        command: the commanded sweep.
        prominence: the force peak's prominence (N, >= 0).
        nodule_xy_mm: the nodule's centre (mm) when it is in the sweep's reach, else None
            (the peak then sits on a surface irregularity in the middle of the path and
            the taxels see no bump).
        rng: the sweep's random stream; drawn in this order: the irregularity's place
            (out of reach only), force noise, x and y noise, tactile noise.
        tissue_id: the recording's tissue id.
    """
    target = _peak_at(command, nodule_xy_mm, rng)
    t_f, force, indentation = _force(proto, command, prominence, target, rng)
    t_p, x, y = _position(proto, command, rng)
    t_t, tactile, taxels = _tactile(proto, command, prominence, nodule_xy_mm, rng)
    t3 = proto.t_sweep_start_s
    return SweepRecording.from_arrays(
        direction=command.direction, stiffness=command.stiffness_nm_per_rad,
        force_time=t_f, force=force, indentation=indentation, position_time=t_p, x=x, y=y,
        tactile_time=t_t, tactile=tactile, taxel_positions=taxels,
        commanded_start_mm=command.start_mm, commanded_length_mm=command.length_mm,
        commanded_speed_mm_per_s=command.speed_mm_per_s,
        commanded_indentation_mm=command.indentation_mm, tissue_id=tissue_id,
        tactile_full_scale=DEFAULT_TACTILE_FULL_SCALE,
        extra={"simulated": 1, "sim_model": "table", "sequence": command.sequence,
               "t_sweep_start_s": t3, "t_sweep_end_s": t3 + proto.sweep_s},
    )


def _sweep_axis(command: SweepCommand) -> tuple[int, float]:
    """(axis index, sign) of the reported point's travel: lateral +y, longitudinal -x."""
    return (1, 1.0) if command.direction == "lateral" else (0, -1.0)


def _travel(proto, command: SweepCommand, t: np.ndarray) -> np.ndarray:
    """Signed travel (mm) along the sweep axis at times ``t`` (s): 0 before the sweeping
    period, the commanded speed during it, the full length after."""
    _, sign = _sweep_axis(command)
    return sign * command.speed_mm_per_s * np.clip(t - proto.t_sweep_start_s, 0.0,
                                                   proto.sweep_s)


def _sweeping(proto, t: np.ndarray) -> np.ndarray:
    t3 = proto.t_sweep_start_s
    return (t >= t3) & (t <= t3 + proto.sweep_s)


def _peak_at(command: SweepCommand, nodule_xy_mm, rng) -> float:
    """Where along the sweep axis (mm) the force peak sits."""
    axis, sign = _sweep_axis(command)
    if nodule_xy_mm is not None:
        return nodule_xy_mm[axis]
    return command.start_mm[axis] + sign * command.length_mm * rng.uniform(0.2, 0.8)


def _force(proto, command: SweepCommand, prominence: float, target: float, rng):
    """(time s, normal force N, indentation mm)."""
    axis, _ = _sweep_axis(command)
    d = command.direction
    t_f = proto.force_time()
    ta = proto.approach_s
    ramp = np.clip((t_f - ta) / proto.indent_s, 0.0, 1.0) ** 1.5
    since = np.clip(t_f - ta, 0.0, None)  # relaxing from first contact on
    relax = 1.0 - _RELAX_FRACTION * (1.0 - np.exp(-since / _RELAX_TIME_S))
    base = BASE_FORCE_N[d] * (command.stiffness_nm_per_rad / 0.68) ** 0.9
    base *= command.indentation_mm / SWEEP_DEFAULTS[d]["commanded_indentation_mm"]
    s_f = command.start_mm[axis] + _travel(proto, command, t_f)
    bump = np.exp(-0.5 * ((s_f - target) / _PEAK_WIDTH_MM) ** 2)
    clean = base * ramp * relax + np.where(_sweeping(proto, t_f), prominence * bump, 0.0)
    noisy = clean + _FORCE_NOISE_N * rng.standard_normal(t_f.shape)
    force = np.round(noisy / _FORCE_RESOLUTION_N) * _FORCE_RESOLUTION_N
    above = proto.approach_mm * np.clip(1.0 - t_f / ta, 0.0, 1.0)
    return t_f, force, command.indentation_mm * ramp - above


def _position(proto, command: SweepCommand, rng):
    """(time s, x mm, y mm) of the reported point: the commanded path plus noise."""
    axis, _ = _sweep_axis(command)
    t_p = proto.position_time()
    x = np.full(t_p.shape, command.start_mm[0]) + _POSITION_NOISE_MM * rng.standard_normal(
        t_p.shape)
    y = np.full(t_p.shape, command.start_mm[1]) + _POSITION_NOISE_MM * rng.standard_normal(
        t_p.shape)
    (y if axis == 1 else x)[:] += _travel(proto, command, t_p)
    return t_p, x, y


def _tactile(proto, command: SweepCommand, prominence: float, nodule_xy_mm, rng):
    """(time s, taxel readings in [0, 1], taxel positions mm)."""
    from jaxpalp.sim import vlm_probe

    axis, _ = _sweep_axis(command)
    t_t = proto.tactile_time()
    taxels = vlm_probe().taxel_positions_mm
    moved = _travel(proto, command, t_t)
    px = command.start_mm[0] + (moved if axis == 0 else np.zeros_like(t_t))
    py = command.start_mm[1] + (moved if axis == 1 else np.zeros_like(t_t))
    contact = np.clip((t_t - proto.approach_s) / proto.indent_s, 0.0, 1.0)
    contact = contact * _TACTILE_CONTACT[command.direction]
    tactile = np.repeat(contact[:, None], len(taxels), axis=1)
    if nodule_xy_mm is not None:
        dx = px[:, None] + taxels[None, :, 0] - nodule_xy_mm[0]
        dy = py[:, None] + taxels[None, :, 1] - nodule_xy_mm[1]
        amp = np.tanh(prominence) * 0.7
        moving = _sweeping(proto, t_t)[:, None]
        tactile = tactile + moving * amp * np.exp(-0.5 * (dx**2 + dy**2) / _TACTILE_WIDTH_MM**2)
    tactile = np.clip(tactile + _TACTILE_NOISE * rng.standard_normal(tactile.shape), 0.0, 1.0)
    return t_t, tactile, taxels
