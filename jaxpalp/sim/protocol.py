"""The sweep protocol (static configuration) and the z actuator that executes it.

A ``Protocol`` fixes the periods of one sweep (paper, "Sweeping directions"): approach P1
and indentation P2, the sweeping period P3 at constant speed, and the hold P4, and with them
the shapes of every simulated array. ``lateral_protocol`` / ``longitudinal_protocol`` are
the paper's two sweeps.

The z actuator follows the commanded indentation through a first-order lag (its position
loop, time constant ``Protocol.actuator_lag_s``): ``actuator_lag`` filters a sampled
command, and ``lagged_indentation_mm`` is the closed-form response after the command
reaches ``indentation_mm`` at the start of P3 (the one formula for P3, P4 and the 10 kHz
indentation stream).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..grid import check_direction
from ..recording import FORCE_RATE_HZ, POSITION_RATE_HZ, TACTILE_RATE_HZ

#: Sample rate (Hz) of the quasi-static periods P1, P2, P4.
QUASI_STATIC_RATE_HZ = 100.0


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
        zero_along_mm: where the zero indentation is detected, as the distance (mm) along
            the sweep from its start point: 0 (the paper's: at the start), or e.g.
            ``length_mm / 2`` for a touch-down at the sweep's middle (over the nodule
            estimate, for a longitudinal line centred on it) before the probe moves to the
            start; the surface relief between that point and the nodule is what repeated
            sweeps of one line share (docs/evaluation.md).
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
    zero_along_mm: float = 0.0

    def __post_init__(self):
        check_direction(self.direction, "Protocol.direction")
        for name in ("indentation_mm", "length_mm", "speed_mm_s", "approach_s",
                     "approach_mm", "indent_s", "hold_s", "actuator_lag_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"Protocol.{name}: expected a finite number > 0, got {v!r}")
        if not (isinstance(self.zero_along_mm, int | float)
                and 0.0 <= self.zero_along_mm <= self.length_mm):
            raise ValueError(
                f"Protocol.zero_along_mm: expected a distance in [0, length_mm = "
                f"{self.length_mm}] mm, got {self.zero_along_mm!r}"
            )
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
        """Start of the sweeping period P3 (s), from the start of P1."""
        return self.approach_s + self.indent_s

    @property
    def duration_s(self) -> float:
        """Duration of the whole sweep, P1 to P4 (s)."""
        return self.t_sweep_start_s + self.sweep_s + self.hold_s

    @property
    def n_pre(self) -> int:
        """Quasi-static samples of P1 + P2 (100 Hz), the last one at the sweep start."""
        return int(round(self.t_sweep_start_s * QUASI_STATIC_RATE_HZ)) + 1

    @property
    def n_hold(self) -> int:
        """Quasi-static samples of P4 (100 Hz), the first one at the end of P3."""
        return int(round(self.hold_s * QUASI_STATIC_RATE_HZ)) + 1

    @property
    def n_sweep(self) -> int:
        """10 kHz samples of P3."""
        return int(round(self.sweep_s * FORCE_RATE_HZ))

    @property
    def n_rows(self) -> int:
        """Rows of P3 (``row_steps`` 10 kHz samples each)."""
        return self.n_sweep // self.row_steps

    @property
    def n_force(self) -> int:
        """10 kHz force / indentation samples of the whole sweep."""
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
    factories = {"lateral": lateral_protocol, "longitudinal": longitudinal_protocol}
    return factories[check_direction(direction)](**overrides)


# ---------------------------------------------------------------------------------------
# The z actuator
# ---------------------------------------------------------------------------------------


def indentation_command_pre(protocol: Protocol) -> np.ndarray:
    """Commanded indentation (mm) at the 100 Hz samples of P1 + P2 (numpy, static).

    P1 descends linearly from ``approach_mm`` above the zero (negative indentation) to 0
    in ``approach_s``; P2 ramps to ``indentation_mm`` in ``indent_s`` and stays there.
    """
    t = np.arange(protocol.n_pre) / QUASI_STATIC_RATE_HZ
    p1 = -protocol.approach_mm * (1.0 - t / protocol.approach_s)
    p2 = protocol.indentation_mm * (t - protocol.approach_s) / protocol.indent_s
    return np.where(t < protocol.approach_s, p1, np.minimum(p2, protocol.indentation_mm))


def actuator_lag(cmd, tau_s, dt_s):
    """First-order lag of a commanded signal sampled every ``dt_s`` s (the z actuator's
    position loop, time constant ``tau_s`` s), exact for a command held over each step."""
    a = jnp.exp(-dt_s / tau_s)

    def step(y, u):
        y = a * y + (1.0 - a) * u
        return y, y

    _, y = jax.lax.scan(step, cmd[0], cmd)
    return y


def lagged_indentation_mm(protocol: Protocol, ind_start_mm, t_s):
    """Actual indentation (mm) ``t_s`` s after the start of P3.

    From P3 on the command is ``indentation_mm``; the actuator, at ``ind_start_mm`` when
    P3 starts, approaches it exponentially with time constant ``actuator_lag_s``.
    """
    target = protocol.indentation_mm
    return target - (target - ind_start_mm) * jnp.exp(-t_s / protocol.actuator_lag_s)


# ---------------------------------------------------------------------------------------
# The robot's path
# ---------------------------------------------------------------------------------------


def travel_mm(protocol: Protocol, t_s):
    """Signed distance (mm) the robot has moved along the sweep axis at times ``t_s`` (s,
    from the start of P1): nothing before P3, ``speed_mm_s`` during it, all of
    ``length_mm`` after."""
    return protocol.sweep_sign * protocol.speed_mm_s * jnp.clip(
        t_s - protocol.t_sweep_start_s, 0.0, protocol.sweep_s)


def along_path(x0_mm, y0_mm, distance_mm, axis: int):
    """(x, y) (mm) of a point that starts at (x0, y0) and travels ``distance_mm`` along the
    sweep axis (0: x, 1: y)."""
    x = x0_mm + (distance_mm if axis == 0 else 0.0 * distance_mm)
    y = y0_mm + (distance_mm if axis == 1 else 0.0 * distance_mm)
    return x, y
